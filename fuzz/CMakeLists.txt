# libFuzzer targets (clang only): scripts/fuzz.sh configures a separate build
# with the sanitizers and -DKNOTCAST_BUILD_FUZZERS=ON, builds and runs them.
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "the fuzz targets need clang (CXX=clang++)")
endif()

function(knotcast_add_fuzzer name source)
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE ${ARGN})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
endfunction()

knotcast_add_fuzzer(container_decoder_fuzzer container_decoder_fuzzer.cc knotcast_codec)
knotcast_add_fuzzer(packet_fuzzer packet_fuzzer.cc knotcast_codec)
target_compile_definitions(packet_fuzzer PRIVATE KNOTCAST_FUZZ_SEED_KC="${CMAKE_CURRENT_SOURCE_DIR}/seeds/small.kc")
# The packet target drives the receiver state (codec/src) directly, to copy it.
target_include_directories(packet_fuzzer PRIVATE ${PROJECT_SOURCE_DIR}/codec/src ${PROJECT_BINARY_DIR}/proto)
target_link_libraries(packet_fuzzer PRIVATE knotcast_proto)

# The datagram target feeds the receiver (net/src) directly.
knotcast_add_fuzzer(datagram_fuzzer datagram_fuzzer.cc knotcast_net knotcast_codec)
target_compile_definitions(datagram_fuzzer PRIVATE KNOTCAST_FUZZ_SEED_KC="${CMAKE_CURRENT_SOURCE_DIR}/seeds/small.kc"
                                                   ASIO_STANDALONE ASIO_NO_DEPRECATED)
target_include_directories(datagram_fuzzer PRIVATE ${PROJECT_SOURCE_DIR}/net/src ${ASIO_INCLUDE_DIR})
