# GoogleTest suite: one binary per module, registered with gtest_discover_tests.
find_package(GTest REQUIRED)
include(GoogleTest)

# The synthetic clip with known motion (demo/synthetic_clip.h) comes with knotcast_demo_support.

# knotcast_add_test(NAME SOURCE [INTERNAL] [LIBS ...]): INTERNAL tests also see codec/src.
function(knotcast_add_test name source)
  cmake_parse_arguments(ARG "INTERNAL" "" "LIBS" ${ARGN})
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE knotcast_codec ${ARG_LIBS} GTest::gtest_main)
  if(ARG_INTERNAL)
    target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/codec/src ${PROJECT_BINARY_DIR}/proto)
    target_link_libraries(${name} PRIVATE knotcast_proto opencv_core opencv_imgproc opencv_imgcodecs opencv_videoio
                                          opencv_video)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endfunction()

knotcast_add_test(mesh_test mesh_test.cc INTERNAL)
knotcast_add_test(rbf_test rbf_test.cc)
knotcast_add_test(warp_test warp_test.cc INTERNAL)
knotcast_add_test(tps_warp_test tps_warp_test.cc INTERNAL)
knotcast_add_test(range_coder_test range_coder_test.cc INTERNAL)
knotcast_add_test(knot_coding_test knot_coding_test.cc INTERNAL)
knotcast_add_test(container_test container_test.cc INTERNAL)
knotcast_add_test(decoder_test decoder_test.cc INTERNAL LIBS knotcast_demo_support)
knotcast_add_test(still_image_test still_image_test.cc INTERNAL LIBS PkgConfig::AOM knotcast_demo_support)
knotcast_add_test(tracker_test tracker_test.cc LIBS knotcast_tracker knotcast_demo_support)
target_include_directories(tracker_test PRIVATE ${PROJECT_SOURCE_DIR}/tracker/src)
knotcast_add_test(roundtrip_test roundtrip_test.cc INTERNAL LIBS knotcast_tracker knotcast_demo_support)
knotcast_add_test(net_test net_test.cc INTERNAL LIBS knotcast_net knotcast_demo_support)
knotcast_add_test(seq_window_test seq_window_test.cc)
knotcast_add_test(animation_test animation_test.cc LIBS knotcast_tracker knotcast_demo_support)
if(TARGET knotcast_demo_support)
  knotcast_add_test(bd_rate_test bd_rate_test.cc LIBS knotcast_demo_support)
endif()
target_include_directories(seq_window_test PRIVATE ${PROJECT_SOURCE_DIR}/net/src)
knotcast_add_test(datagram_seal_test datagram_seal_test.cc LIBS knotcast_net)
target_include_directories(datagram_seal_test PRIVATE ${PROJECT_SOURCE_DIR}/net/src)

if(TARGET knotcast)
  knotcast_add_test(cli_test cli_test.cc INTERNAL LIBS knotcast_demo_support)
  target_compile_definitions(cli_test PRIVATE KNOTCAST_BIN="$<TARGET_FILE:knotcast>")
  add_dependencies(cli_test knotcast)
endif()

# The installed package: cmake --install into a temporary prefix, then build
# and run a consumer with find_package(knotcast), and check pkg-config.
add_test(NAME install_consumer_cmake
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/install_consumer.sh cmake ${CMAKE_BINARY_DIR}
          ${CMAKE_CURRENT_SOURCE_DIR}/consumer ${CMAKE_CURRENT_BINARY_DIR}/install_cmake ${CMAKE_COMMAND})
add_test(NAME install_consumer_pkgconfig
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/install_consumer.sh pkgconfig ${CMAKE_BINARY_DIR}
          ${CMAKE_CURRENT_SOURCE_DIR}/consumer ${CMAKE_CURRENT_BINARY_DIR}/install_pkgconfig ${CMAKE_COMMAND})
set_tests_properties(install_consumer_cmake install_consumer_pkgconfig PROPERTIES TIMEOUT 300)
