# Streaming over UDP: standalone Asio (header-only, Debian's libasio-dev) inside.
find_path(ASIO_INCLUDE_DIR asio.hpp REQUIRED)
find_package(Threads REQUIRED)
add_library(knotcast_net
  src/datagram_seal.cc
  src/impairment.cc
  src/receiver.cc
  src/sender.cc
  src/udp_port.cc)
add_library(knotcast::net ALIAS knotcast_net)
target_include_directories(knotcast_net
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src ${ASIO_INCLUDE_DIR})
target_compile_definitions(knotcast_net PRIVATE ASIO_STANDALONE ASIO_NO_DEPRECATED)
# libsodium (libsodium-dev, found in the top CMakeLists.txt): ChaCha20-Poly1305 for sealed streams.
target_link_libraries(knotcast_net PUBLIC knotcast_codec PRIVATE knotcast_proto Threads::Threads PkgConfig::SODIUM)
set_target_properties(knotcast_net PROPERTIES OUTPUT_NAME knotcast_net EXPORT_NAME net)
install(TARGETS knotcast_net EXPORT knotcastTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/knotcast DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
