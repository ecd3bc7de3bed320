// `knotcast bench`'s rate-quality suite: knotcast at a ladder of bitrates
// and classical codecs through the ffmpeg program at constant-quality
// ladders that bracket knotcast's range, all measured alike (DESIGN.md,
// "How figures are counted"), with BD-rates and the saving at equal SSIM.
#ifndef KNOTCAST_DEMO_RATE_QUALITY_H_
#define KNOTCAST_DEMO_RATE_QUALITY_H_

#include <functional>
#include <string>
#include <vector>

#include "bd_rate.h"
#include "json.h"
#include "pipeline.h"
#include "quality.h"

namespace knotcast::demo {

// The classical codecs, each given one keyframe at the start and charged its
// raw bitstream only: x264 veryslow/tune ssim (Annex B), x264 veryfast/
// zerolatency ("x264rt"), libvpx-vp9 good (IVF less its headers) and
// libaom-av1 (OBUs). One thread each.
enum class ClassicalCodec { kX264, kX264Rt, kVp9, kAv1 };
const char* CodecName(ClassicalCodec c);
// "x264,x264rt,vp9,av1" (any subset, any order).
bool ParseCodecs(const std::string& list, std::vector<ClassicalCodec>* out, std::string* error);

// An input of this name is a synthetic clip made on the spot (320x240, 10 s).
inline constexpr const char* kSyntheticInput = "synthetic";

struct RateQualityConfig {
  std::vector<std::string> inputs;
  std::string out_dir;  // report.json, report.md, rd.png; scratch/ inside for the streams
  std::vector<ClassicalCodec> codecs = {ClassicalCodec::kX264, ClassicalCodec::kX264Rt, ClassicalCodec::kVp9,
                                        ClassicalCodec::kAv1};
  std::vector<double> kbps = {4, 6, 8, 12, 16};  // knotcast's ladder, kbit/s
  Region roi;                // the face region; whole: the tracker's detector finds it
  EncodeOptions knotcast;    // knotcast's other options (kbps is set per point)
  int max_codec_points = 10; // per codec and clip: the ladder stops here
  size_t max_frames = 0;     // the first this many frames of each input; 0: all
  bool keep_streams = false; // keep scratch/ (the streams and decoded videos)
  std::function<void(const std::string&)> progress;  // one line at a time, no newline
};

struct RatePoint {
  std::string setting;  // "8 kbit/s", "crf 41" or "crf 41, 1/2 size, 1/2 rate"
  double kbps = 0;      // bytes x 8 / duration
  Quality full, face;
  double seconds = 0;   // encoding time
};

struct CodecCurve {
  std::string codec;
  std::vector<RatePoint> points;  // by rising rate
  std::vector<RdPoint> Curve(bool face, bool psnr) const;
};

struct ClipResult {
  std::string input;
  int width = 0, height = 0;
  size_t frames = 0;
  double duration_s = 0;
  Region face;  // whole: no face region
  Quality frozen_full, frozen_face;
  CodecCurve knotcast;
  // Per codec: its constant-quality ladder at the clip's size and frame rate
  // (DESIGN.md's main comparison), and, where that ladder cannot reach down
  // to knotcast's rates, the harder comparison: the same ladder also at half
  // and quarter size and frame rate (upscaled and repeated for measuring),
  // every point in one curve, of which the BD figures take the best at each
  // rate (the Pareto front).
  std::vector<CodecCurve> classical;
  std::vector<CodecCurve> classical_any_size;
  JsonObject Json() const;  // the points, the BD-rates and the savings
};

// Runs the suite over every input; writes DIR/report.json, DIR/report.md and DIR/rd.png.
Result<std::vector<ClipResult>> RunRateQuality(const RateQualityConfig& config);

// Resolution scaling: one clip scaled (and cropped to the aspect) to each
// size, knotcast at one rate there, and the rate x264 (veryslow, tune ssim)
// needs for the same full-frame SSIM: at its own size and frame rate, and at
// any of the smaller ones. DIR/scaling.json, DIR/scaling.md, DIR/scaling.png.
struct ScalingConfig {
  std::string input;
  std::string out_dir;
  std::vector<std::pair<int, int>> sizes = {{320, 180}, {640, 360}, {1280, 720}, {1920, 1080}};
  double kbps = 8;
  size_t max_frames = 0;
  EncodeOptions knotcast;
  std::function<void(const std::string&)> progress;
};

struct ScalingRow {
  int width = 0, height = 0;
  RatePoint knotcast;
  Result<double> x264_kbps = InvalidArgument("not measured");           // same size and rate
  Result<double> x264_any_size_kbps = InvalidArgument("not measured");  // best of any size and rate
  double x264_floor_kbps = 0;  // its ladder's lowest rate at the same size
};

Result<std::vector<ScalingRow>> RunScaling(const ScalingConfig& config);

// The saving at equal quality at a knotcast point: the rate `codec` needs for
// the point's quality over the point's rate (an error beyond its ladder).
Result<double> SavingAt(const CodecCurve& codec, const RatePoint& point, bool face);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_RATE_QUALITY_H_
