// `knotcast bench --suite params`: what the knots cost, and whether the
// picture keeps up with the simple coder's at the same knot precision.
//
// Each input is encoded as given (the figure of record: the encoder's own
// settings, 64 knots unless told), then at fixed knot steps twice: by
// knotcast's coder (prediction from the decoded history, each knot's step
// chosen by rate and distortion) and by the simple one (`--rd-lambda 0
// --no-history`: the tracker's knots, predicted from the frame before). Every
// encode is decoded and measured against the input with FFmpeg's SSIM, on the
// whole frame and on the face.
#ifndef KNOTCAST_DEMO_PARAMS_SUITE_H_
#define KNOTCAST_DEMO_PARAMS_SUITE_H_

#include <string>
#include <vector>

#include "json.h"
#include "knotcast/status.h"
#include "pipeline.h"
#include "quality.h"

namespace knotcast::demo {

// The compact operating point: a knot step 7/3 of the default (1 3/4 pixel
// at 240x176), a heavier weight on each knot's bits, a ceiling on their
// mean bits a frame that raises the weight where the motion needs more, 5
// knot packets a second (at 30 fps one every 6 frames: 167 ms of latency
// against the default's 100), and the face's knots' error counted twice, so
// that under the ceiling the bits go to the face. At 5 packets a second each
// packet has more motion to code against the same ceiling, so the weight
// rises less than at 6 (38 runs, 10 clips at 6-10 kbit/s: no loss of SSIM
// against the simple coder at 5, four at 6, of up to 0.004). Where knots are
// most of what is sent (an avatar driven by them, the lowest rates) it
// halves their bits; at 8 kbit/s the default puts them to better use.
int CompactKnotStep(int width, int height);
constexpr double kCompactRdLambda = 300;
// The ceiling's controller overshoots by up to about 5 % (on clips with
// many cuts and large faces, 50.6 bits a frame under a ceiling of 48), so it
// sits 8 % under the 50 bits the compact point is meant to keep to.
constexpr double kCompactKnotBits = 46;
constexpr double kCompactPacketRate = 5;
constexpr double kCompactFaceWeight = 2;

// A knot precision to compare the coders at.
struct KnotPrecision {
  int step = 0;           // 1/8 pixel
  double rd_lambda = -1;  // < 0: the encoder's default
  double knot_bits = 0;   // EncoderConfig::knot_bits_per_frame
  double packet_rate = 0; // knot packets a second; 0: the options' packet rate
  double face_weight = 0; // EncoderConfig::face_weight; 0: the options'
};

struct ParamsConfig {
  std::string input;
  EncodeOptions options;  // as given; options.knots 0 means 64 here
  // Precisions to compare the coders at. Empty: options.quant_step with
  // options' λ and knot bits when a step was given, else the default step
  // and the compact point.
  std::vector<KnotPrecision> precisions;
  Region roi;             // the face; whole: the face the tracker found
  std::string work_dir;   // temporary files, removed as they are measured
};

// One encode, decoded and measured.
struct ParamsCoding {
  int step = 0;          // the knot step asked for (0: rate control's)
  double rd_lambda = 0;  // as the encoder used it
  double knot_bits = 0;
  double face_weight = 1;
  double packet_rate = 0;  // as asked for; 0: automatic
  bool history = true;
  int width = 0, height = 0;
  size_t frames = 0, knots = 0, keyframes = 0, updates = 0;
  double fps = 0;
  double mean_knots = 0;  // knots of the view each parameter frame moves, border knots included
  double param_bits_per_frame = 0, param_bits_per_packet = 0, packets_per_second = 0, param_kbps = 0, kbps = 0;
  double ssim = 0, face_ssim = 0;  // FFmpeg's "All"; face_ssim 0 without a face
  void AddTo(JsonObject* j) const;
  JsonObject Json() const {
    JsonObject j;
    AddTo(&j);
    return j;
  }
};

// knotcast's coder and the simple one at one knot precision.
struct ParamsPrecision {
  ParamsCoding knotcast, simple;
  // What a better coder must keep: no SSIM lost against the simple coder,
  // on the frame or on the face.
  bool no_ssim_loss() const { return knotcast.ssim >= simple.ssim && knotcast.face_ssim >= simple.face_ssim; }
  double bit_ratio() const {
    return simple.param_bits_per_frame > 0 ? knotcast.param_bits_per_frame / simple.param_bits_per_frame : 0;
  }
  JsonObject Json() const;
};

struct ParamsResult {
  std::string input;
  ParamsCoding given;  // the options as given
  Region roi;
  std::vector<ParamsPrecision> precisions;
  JsonObject Json() const;  // the input and given's fields, then the face region and the precisions
};

Result<ParamsResult> RunParams(const ParamsConfig& config);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_PARAMS_SUITE_H_
