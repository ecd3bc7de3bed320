# Google Benchmark program: build/bin/knotcast_bench. It reaches the codec's
# internals (warp, mesh, knot coder) through codec/src and the receiver's
# state machine through net/src, so it is not installed.
find_package(benchmark REQUIRED)

add_executable(knotcast_bench knotcast_bench.cc)
target_include_directories(knotcast_bench PRIVATE
  ${PROJECT_SOURCE_DIR}/codec/src
  ${PROJECT_SOURCE_DIR}/net/src
  ${PROJECT_BINARY_DIR}/proto)
target_link_libraries(knotcast_bench PRIVATE
  knotcast_codec knotcast_tracker knotcast_net knotcast_proto
  opencv_core opencv_imgproc opencv_video opencv_videoio
  benchmark::benchmark)

# WebP against AV1 for keyframe pictures at equal SSIM (FFmpeg's): build/bin/knotcast_keyframe_codecs.
if(TARGET knotcast_demo_support)
  add_executable(knotcast_keyframe_codecs keyframe_codecs.cc)
  target_include_directories(knotcast_keyframe_codecs PRIVATE ${PROJECT_SOURCE_DIR}/codec/src)
  target_link_libraries(knotcast_keyframe_codecs PRIVATE knotcast_codec knotcast_demo_support opencv_core opencv_imgcodecs)
endif()
