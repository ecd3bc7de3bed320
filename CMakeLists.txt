cmake_minimum_required(VERSION 3.22)
project(knotcast VERSION 0.1.0 LANGUAGES CXX)

option(KNOTCAST_BUILD_TESTS "Build the GoogleTest suite" ON)
option(KNOTCAST_BUILD_DEMOS "Build the knotcast command-line program" ON)
option(KNOTCAST_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(KNOTCAST_BUILD_FUZZERS "Build the libFuzzer targets (clang; see scripts/fuzz.sh)" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

include(GNUInstallDirs)

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs videoio video objdetect features2d highgui)
find_package(Protobuf REQUIRED)
# libaom (AV1 keyframe pictures) ships a pkg-config file, no CMake package.
find_package(PkgConfig REQUIRED)
pkg_check_modules(AOM REQUIRED IMPORTED_TARGET aom>=3)
# libwebp (WebP keyframe pictures, --keyframe-codec webp) likewise.
pkg_check_modules(WEBP REQUIRED IMPORTED_TARGET libwebp)
# libsodium seals streams (net/); its pkg-config file is all it ships.
pkg_check_modules(SODIUM REQUIRED IMPORTED_TARGET libsodium)

add_compile_options(-Wall -Wextra)

add_subdirectory(proto)
add_subdirectory(codec)
add_subdirectory(tracker)
add_subdirectory(net)
if(KNOTCAST_BUILD_DEMOS)
  add_subdirectory(demo)
endif()
if(KNOTCAST_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(KNOTCAST_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()
if(KNOTCAST_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# Installed CMake package: find_package(knotcast) gives knotcast::codec and knotcast::tracker.
include(CMakePackageConfigHelpers)
install(EXPORT knotcastTargets NAMESPACE knotcast:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/knotcast)
configure_package_config_file(cmake/knotcastConfig.cmake.in
  ${CMAKE_BINARY_DIR}/knotcastConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/knotcast)
write_basic_package_version_file(${CMAKE_BINARY_DIR}/knotcastConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_BINARY_DIR}/knotcastConfig.cmake ${CMAKE_BINARY_DIR}/knotcastConfigVersion.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/knotcast)
# pkg-config's opencv4 is all of OpenCV in one module: the .pc names the
# four OpenCV libraries the installed ones use instead, where this build
# found them (file(GENERATE) resolves the targets' directory).
configure_file(cmake/knotcast.pc.in ${CMAKE_BINARY_DIR}/knotcast.pc.in.configured @ONLY)
file(GENERATE OUTPUT ${CMAKE_BINARY_DIR}/knotcast.pc INPUT ${CMAKE_BINARY_DIR}/knotcast.pc.in.configured)
install(FILES ${CMAKE_BINARY_DIR}/knotcast.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
