add_library(knotcast_demo_support STATIC animation_suite.cc animate_command.cc avatar.cc bd_rate.cc params_suite.cc pipeline.cc quality.cc rate_quality.cc rd_plot.cc speed_suite.cc streaming.cc synthetic_clip.cc video_io.cc wire_models.cc)
target_include_directories(knotcast_demo_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
# The animation command's JSON files (KEYS.json, EX.json) are read with nlohmann's JSON.
find_package(nlohmann_json 3 REQUIRED)
target_link_libraries(knotcast_demo_support PRIVATE nlohmann_json::nlohmann_json)
target_link_libraries(knotcast_demo_support PUBLIC knotcast_codec knotcast_tracker knotcast_net opencv_core opencv_imgproc
                                                   opencv_videoio opencv_video opencv_highgui opencv_imgcodecs)

add_executable(knotcast main.cc)
target_link_libraries(knotcast PRIVATE knotcast_demo_support)
install(TARGETS knotcast RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
