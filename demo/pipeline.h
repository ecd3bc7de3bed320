// File-to-file encoding and decoding, shared by the encode, decode and demo commands.
#ifndef KNOTCAST_DEMO_PIPELINE_H_
#define KNOTCAST_DEMO_PIPELINE_H_

#include <functional>
#include <string>
#include <vector>

#include "avatar.h"
#include "json.h"
#include "knotcast/encoder.h"
#include "knotcast/tracker.h"

namespace knotcast::demo {

struct EncodeOptions {
  double kbps = 8.0;      // <= 0: fixed keyframe quality
  int quality = 50;       // keyframe quality with kbps <= 0
  int knots = 0;           // tracked knots; 0: DefaultKnots(kbps)
  bool face = true;
  int quant_step = 0;     // 1/8 pixel; 0 automatic
  int packet_interval = 0;  // knots every N frames; 0 automatic
  WarpKind warp = WarpKind::kMesh;
  bool inbetween_given = false;  // false: DefaultInbetween() of the packet interval
  InbetweenKind inbetween = InbetweenKind::kLinear;
  double packet_rate = 0;   // knot packets a second; 0: packet_interval decides
  double rd_lambda = -1;    // EncoderConfig::knot_rd_lambda; < 0: its default
  double knot_bits = 0;     // EncoderConfig::knot_bits_per_frame
  double face_weight = 1;   // EncoderConfig::face_weight
  int knot_search_passes = EncoderConfig().knot_search_passes;
  bool history = true;      // EncoderConfig::predict_from_history
  KeyframeCodec keyframe_codec = EncoderConfig().keyframe_codec;
  bool view_updates = true;  // EncoderConfig::view_updates
  bool tone = true;          // EncoderConfig::tone_compensation
  int view_memory = int(StreamInfo().view_memory);  // StreamInfo::view_memory
  int view_candidates = EncoderConfig().view_candidates;
  ViewRanking view_ranking = EncoderConfig().view_ranking;
  bool quiet = false;
};

// Knots to track when the user gives no number: 96 from 8 kbit/s (where the
// knots' motion coding leaves room for them and they measured better than
// 48 against x264), 48 below, where 96 take so much of the budget that rate
// control missed 6 and 7 kbit/s by 12 %.
int DefaultKnots(double kbps);

struct FrameStat {
  size_t bytes = 0;  // container bytes of this frame's packet
  KeyframeReason keyframe = KeyframeReason::kNone;
  double error = 0;
  size_t knots = 0;  // knots of the view shown, border knots included
  bool view_update = false;
  bool view_switch = false;
  uint32_t view_id = 0;
  uint32_t picture_scale = 0;  // of a keyframe's or update's picture (EncodedFrame::picture_scale)
};

struct EncodeStats {
  int width = 0, height = 0;
  uint32_t fps_num = 0, fps_den = 1;
  size_t frames = 0;
  double duration_s = 0;
  uint64_t bytes = 0;
  size_t keyframes = 0;
  size_t updates = 0;  // view updates (EncodedFrame::view_update)
  uint64_t keyframe_bytes = 0, param_bytes = 0, update_bytes = 0;
  size_t switches = 0;     // records that show a stored view again (EncodedFrame::view_switch)
  size_t views_reused = 0; // distinct views shown again after another was shown
  // Frames whose record is a knot packet or empty: not keyframes, not updates.
  size_t param_frames() const { return frames - keyframes - updates; }
  size_t knots = 0;              // most knots in any view, border knots included
  double codec_seconds = 0;      // tracker + encoder, video reading excluded
  FaceBox face;                  // first face the tracker found
  std::string warning;
  std::vector<FrameStat> per_frame;

  double kbps() const { return duration_s > 0 ? bytes * 8.0 / duration_s / 1000.0 : 0; }
  JsonObject Json() const;
};

struct DecodeStats {
  size_t frames = 0;
  uint64_t bytes = 0;
  double duration_s = 0;
  double codec_seconds = 0;      // decoder only, writing excluded
  JsonObject Json() const;
};

// With `live`, each batch of records also goes to it as it comes out, with
// the encoder (for a receiver's requests), and the frames are read no
// faster than the clip's frame rate (a live source). `output` may then be
// empty: no file.
using LiveRecords = std::function<Status(const StreamInfo&, const std::vector<EncodedFrame>&, Encoder*)>;
Result<EncodeStats> EncodeFile(const std::string& input, const std::string& output, const EncodeOptions& options,
                               const LiveRecords& live = {});
// With `avatar`, what is written is the avatar driven by the stream's knots.
Result<DecodeStats> DecodeFile(const std::string& input, const std::string& output, AvatarDriver* avatar = nullptr);

Status WriteTextFile(const std::string& path, const std::string& text);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_PIPELINE_H_
