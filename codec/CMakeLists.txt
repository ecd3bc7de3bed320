add_library(knotcast_codec
  src/animation.cc
  src/container.cc
  src/decoder.cc
  src/encoder.cc
  src/knot_coding.cc
  src/mesh.cc
  src/motion_history.cc
  src/rbf.cc
  src/range_coder.cc
  src/receiver_state.cc
  src/still_image.cc
  src/warp.cc)
add_library(knotcast::codec ALIAS knotcast_codec)
# Floating point that encoder and decoder must compute identically (the motion
# subspace, the in-betweening weights): no fused multiply-add, whatever the
# target allows.
set_source_files_properties(src/motion_history.cc src/receiver_state.cc PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
target_include_directories(knotcast_codec
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
# Eigen is header-only and used inside the library only: nothing to export.
target_link_libraries(knotcast_codec PRIVATE $<BUILD_INTERFACE:Eigen3::Eigen> knotcast_proto opencv_core opencv_imgproc PkgConfig::AOM PkgConfig::WEBP)
set_target_properties(knotcast_codec PROPERTIES OUTPUT_NAME knotcast_codec EXPORT_NAME codec)
install(TARGETS knotcast_codec EXPORT knotcastTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/knotcast DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
