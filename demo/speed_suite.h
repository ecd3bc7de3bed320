// `knotcast bench --suite speed`: whole-process encode and decode speed of
// knotcast against x264 (ultrafast, zerolatency) and FFmpeg's H.264 decoder
// on the same frames, one thread each, in one run, as ratios; plus the
// Google Benchmark figures of knotcast_bench when it is beside the program.
#ifndef KNOTCAST_DEMO_SPEED_SUITE_H_
#define KNOTCAST_DEMO_SPEED_SUITE_H_

#include <functional>
#include <string>

#include "json.h"
#include "knotcast/status.h"

namespace knotcast::demo {

struct SpeedConfig {
  std::string input;
  std::string knotcast_program;    // the knotcast binary to time
  std::string benchmark_program;   // knotcast_bench; empty or missing: skipped
  double kbps = 8;                 // knotcast's rate
  int x264_crf = 35;               // x264's constant quality (about knotcast's range on calls)
  int repeats = 3;                 // each process is timed this many times; the median counts
  size_t max_frames = 0;           // 0: all
  std::string work_dir;            // temporary files
  std::function<void(const std::string&)> progress;
};

struct SpeedResult {
  size_t frames = 0;
  int width = 0, height = 0;
  double knotcast_encode_fps = 0, knotcast_decode_fps = 0;
  double x264_encode_fps = 0, h264_decode_fps = 0;
  double knotcast_kbps = 0, x264_kbps = 0;
  std::string benchmark_json;  // knotcast_bench's --benchmark_format=json output, or empty
  std::string benchmark_note;  // why it is empty
  // The project's goals: encode at least twice x264 ultrafast, decode at least as fast as H.264.
  static constexpr double kEncodeGoal = 2.0, kDecodeGoal = 1.0;
  double encode_ratio() const { return x264_encode_fps > 0 ? knotcast_encode_fps / x264_encode_fps : 0; }
  double decode_ratio() const { return h264_decode_fps > 0 ? knotcast_decode_fps / h264_decode_fps : 0; }
  std::string Json() const;
};

Result<SpeedResult> RunSpeed(const SpeedConfig& config);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_SPEED_SUITE_H_
