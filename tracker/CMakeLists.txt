add_library(knotcast_tracker src/face_detect.cc src/face_match.cc src/tracker.cc)
add_library(knotcast::tracker ALIAS knotcast_tracker)
target_include_directories(knotcast_tracker
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(knotcast_tracker PUBLIC knotcast_codec
  PRIVATE opencv_core opencv_imgproc opencv_video opencv_objdetect)
set_target_properties(knotcast_tracker PROPERTIES EXPORT_NAME tracker)
install(TARGETS knotcast_tracker EXPORT knotcastTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/knotcast DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
