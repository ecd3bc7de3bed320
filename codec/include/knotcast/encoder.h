// The sender side: frames and their knots in, packets out.
#ifndef KNOTCAST_ENCODER_H_
#define KNOTCAST_ENCODER_H_

#include <cstdint>
#include <memory>
#include <vector>

#include "knotcast/image.h"
#include "knotcast/status.h"
#include "knotcast/stream.h"

namespace knotcast {

// Knots of one frame, as a tracker reports them. The codec adds the fixed
// knots on the frame border itself; these are the moving ones.
struct KnotSet {
  std::vector<Knot> knots;
  std::vector<uint8_t> repaired;  // 1 where a knot was lost and re-predicted from its neighbours
  uint32_t generation = 0;        // changes whenever the set of knots is replaced
  std::vector<uint8_t> on_face;   // 1 where a knot was seeded on a detected face; empty: not known
                                  // (EncoderConfig::face_weight)
};

// Where knots come from: knotcast::Tracker (tracker/) follows them in video;
// a test can report ground truth. The encoder calls Track() once per frame and
// Reseed() on a frame that becomes a keyframe, to start from fresh knots.
class KnotSource {
 public:
  virtual ~KnotSource() = default;
  virtual Result<KnotSet> Track(const FrameView& frame) = 0;
  virtual Result<KnotSet> Reseed(const FrameView& frame) = 0;
  // A scene seen before: finds the knots of a stored view (`knots`, where
  // they are in its picture `view`) in `frame` and tracks on from there, as
  // if the view had been seeded; the result holds them in the same order,
  // flagged repaired where they were not found, with a new generation. A
  // source that cannot returns kUnsupported (the encoder then reseeds).
  virtual Result<KnotSet> Relocate(const FrameView& view, const std::vector<Knot>& knots, const FrameView& frame) {
    (void)view, (void)knots, (void)frame;
    return Unsupported("this knot source cannot relocate a view's knots");
  }
};

// How a keyframe's picture is coded: WebP, or one AV1 intra frame (libaom,
// bare OBUs), which needs 20-50 % fewer bytes at equal SSIM on these
// pictures and takes several times longer to encode.
enum class KeyframeCodec : uint32_t { kWebP = 0, kAv1 = 1 };

// How the encoder ranks the stored views before measuring the best few:
// by the distance of their knot configuration from the frame's, in the
// paper's barycentric (centred, scale-normalised) coordinates; or by the
// paper's learned map, a Gaussian RBF network from configurations to views,
// trained on each view's own configuration and on the views the warp error
// chose at earlier packets.
enum class ViewRanking : uint32_t { kNearest = 0, kRbf = 1 };

constexpr int kMaxKnotSearchPasses = 8;  // EncoderConfig::knot_search_passes
// EncoderConfig::knot_bits_per_frame: how far it may raise the weight on the
// knots' bits, and its largest value.
constexpr double kMaxKnotLambdaRise = 16;
constexpr double kMaxKnotBitsPerFrame = 1e6;

struct EncoderConfig {
  StreamInfo stream;                     // width, height and frame rate: required
  double target_kbps = 8.0;              // whole stream, keyframes and framing included, below 1e6; <= 0:
                                         // fixed quality
  KeyframeCodec keyframe_codec = KeyframeCodec::kAv1;
  int keyframe_quality = 50;             // still-image quality 1..100, used when target_kbps <= 0
  int border_per_edge = 4;               // fixed knots on each frame edge, corners included, 2..64
  int quant_step = 0;                    // knot motion step in 1/8 pixel, 1..64; 0: 1/320 of the larger side,
                                         // moved by rate control
  // Above 0.2 bits a pixel a second (8.4 kbit/s at 240x176) the budget is
  // ample: min_update_interval_s and the seconds of budget a keyframe after
  // the first takes (min_keyframe_interval_s) shrink with the rate, to half
  // at twice that, for more and smaller refreshes.
  double min_keyframe_interval_s = 2.0;  // 0..3600: refreshes no closer than this; cuts and tracking loss override.
                                         // Also the seconds of budget a keyframe after the first may take,
                                         // and how soon after one lost tracking may bring another: before
                                         // that the view is kept (no keyframe storms); cuts alone override
  double scene_cut_threshold = 30.0;     // mean absolute change of a 1/8-scale grey picture, grey levels,
                                         // 0..1e9 (above 255: no cuts)
  double refresh_error = 3.0;            // growth of the analysis error since the last keyframe, grey
                                         // levels, above which a refresh is wanted when the budget allows,
                                         // 0..1e9
  double expected_duration_s = 0;        // length of the stream when known (a file), seconds: keyframes never
                                         // borrow budget beyond it and the last interval spends what is left;
                                         // 0: unknown (live), at most 1e7. A wrong guess costs only rate accuracy.
  double first_keyframe_seconds = 2.5;   // seconds of budget the first keyframe may borrow, 0..3600
  int packet_interval = 0;               // knots sent every N frames (1..16), the receiver in-betweens the
                                         // rest; costs N-1 frames of latency. 0: about 5 per second below
                                         // 6 kbit/s, 8 below 24 kbit/s, every frame above
  double knot_rd_lambda = 100;           // each knot's step minimises its triangles' error against the frame
                                         // (absolute error summed over their pixels, counted as in a 240x176
                                         // picture: about 2-8 thousand a knot, whatever the size) plus this
                                         // times its bits, 0..1e6; 0: the tracker's knots as they are, except
                                         // those clearly better held still
  // With knot_rd_lambda > 0, a ceiling on what the knots cost: the knot
  // records' bits (container framing included) a frame, over the frames that
  // are not keyframes or view updates. While those of the last 2 seconds
  // cost more, the weight on a knot's bits rises by up to 10 % a packet (to
  // at most 16 times knot_rd_lambda); below, it falls back toward
  // knot_rd_lambda. With expected_duration_s the window aims at what is
  // left of the ceiling over the rest of the stream (half to 1.5 times it),
  // so that an overrun is paid back. 0: no ceiling. For streams that are
  // mostly knots (an avatar driven by them) or must keep them under a budget.
  double knot_bits_per_frame = 0;  // 0..kMaxKnotBitsPerFrame
  // With knot_rd_lambda > 0, the knot search counts the error of the knots
  // seeded on a face (KnotSet::on_face, from the view's keyframe) this many
  // times, 1..16: a viewer looks at the face, and under a tight knot budget
  // (knot_bits_per_frame) its knots then get the bits. 1: every knot alike.
  double face_weight = 1.0;
  int knot_search_passes = 4;            // with knot_rd_lambda > 0, passes over the knots, 1..8: after the
                                         // first, a knot whose triangles changed tries a step further or
                                         // back on each axis (a local search of all knots together; 1: each
                                         // knot chosen once, against neighbours not yet moved)
  bool predict_from_history = true;      // knot packets may predict from the motions decoded before (the
                                         // previous one, the motion subspace): 7-20 % fewer bits, but a lost
                                         // packet then puts the receiver off until the next knot refresh
                                         // or keyframe instead of by one frame's motion
  bool view_updates = true;              // a refresh within a shot replaces the view's picture by an AV1
                                         // inter frame predicted from what the receiver shows, instead of
                                         // a keyframe; the knots and tracker go on (bitstream version 4).
                                         // A receiver that lost an update is put right by the next keyframe
                                         // only, so with knot_refresh_s > 0 (a lossy stream without
                                         // feedback) updates are not used
  double min_update_interval_s = 1.0;    // view updates no closer than this, and the seconds of budget one may
                                         // take, 0..3600
  // The receiver keeps stream.view_memory views (bitstream version 5): a
  // keyframe or view update takes an empty slot, else the one shown least
  // recently (a view of other knots first: only views of the knots shown can
  // be shown again). At each knot packet the encoder may switch to a stored
  // view of the same knots: the views nearest the frame's knot configuration
  // are candidates and the warp error decides.
  int view_candidates = 2;               // stored views whose warp error is measured per knot packet, 0..64;
                                         // 0: never switch views
  ViewRanking view_ranking = ViewRanking::kNearest;  // how the candidates are ranked
  double switch_gain = 0.04;             // a switch must lower the warp error by this fraction, [0, 1)
  bool tone_compensation = true;         // knot packets carry a per-channel gain and offset of the picture
                                         // when it lowers the error (webcam exposure, white balance, fades;
                                         // bitstream version 4)
  double knot_refresh_s = 0;             // a self-contained knot packet (from the view's own knots) at
                                         // least this often, so that a receiver that lost packets is
                                         // exact again, 0..3600; 0: only on request (RequestKnotRefresh). A file
                                         // loses nothing; a stream without feedback wants 1-2 s (each
                                         // refresh costs about two knot packets)
};

// kRequested: RequestKnotRefresh() after a view update, which a knot refresh
// cannot restore.
enum class KeyframeReason { kNone = 0, kFirst, kSceneCut, kTrackingLost, kRefresh, kRequested };
const char* KeyframeReasonName(KeyframeReason reason);

struct EncodedFrame {
  std::vector<uint8_t> packet;  // the frame's record: a wire packet (proto/knotcast.proto), or empty
  KeyframeReason keyframe = KeyframeReason::kNone;
  double error = 0;             // mean absolute error of what the receiver shows, grey levels
  size_t knots = 0;             // knots in the view, border knots included
  bool view_update = false;     // the record is a new view made from the view shown (a refresh without a keyframe)
  bool view_switch = false;     // the record shows a view stored earlier again (no pixels sent)
  uint32_t view_id = 0;         // the slot of the view the receiver shows after the record
  uint32_t picture_scale = 0;   // a keyframe's or view update's picture was coded at 1/picture_scale
                                // of the frame's size (1: full size); 0: the record has no picture
};

// The packet interval an encoder with this config uses: config.packet_interval,
// or when that is 0 the automatic one.
int PacketInterval(const EncoderConfig& config);
// The knot step (1/8 pixel) an encoder with quant_step 0 starts from, and
// never goes below: 1/320 of the picture's larger side (6, 3/4 pixel, at 240x176).
int DefaultKnotStep(int width, int height);

// The in-betweening a stream should ask for when the caller has no
// preference: the RBF in time once knot packets are 4 or more frames apart
// (where it measured better than straight lines), linear below.
InbetweenKind DefaultInbetween(int packet_interval);

class Encoder {
 public:
  // `source` is borrowed and must outlive the encoder. Fails (kInvalidArgument)
  // on a config field outside its range above, or NaN.
  static Result<std::unique_ptr<Encoder>> Create(const EncoderConfig& config, KnotSource* source);
  virtual ~Encoder() = default;

  // Takes the next frame in display order and returns the records now ready,
  // one per frame, in order: with packet_interval N the encoder holds up to
  // N-1 frames back until their span is complete, and with N >= 2 a frame
  // that cuts waits for the next one (which tells a cut from a glitch or a
  // flash). A record may be empty (an in-between or unchanged frame): it
  // must still be stored or sent.
  virtual Result<std::vector<EncodedFrame>> Encode(const FrameView& frame) = 0;
  // The records of the frames still held back; call at the end of the stream.
  virtual Result<std::vector<EncodedFrame>> Flush() = 0;
  // What a decoder shows after the last record returned: the encoder decodes its own output.
  virtual const Image& reconstruction() const = 0;
  // The next knot packet is a self-contained refresh (a receiver reported
  // lost packets: Decoder::knots_in_sync() is false there); the next frame a
  // keyframe instead when a view update was sent since the last one (the
  // lost record may have been that update).
  virtual void RequestKnotRefresh() = 0;
  // The next frame is a keyframe (KeyframeReason::kRequested): a receiver
  // has no view, or refused a record that named one it lacks.
  virtual void RequestKeyframe() = 0;
  // What a receiver reports it holds (Decoder::StoredViews). From the first
  // report on, the encoder switches to, reuses and predicts updates from only
  // the stored views the last report lists as the encoder stored them, and a
  // knot refresh requested after a view update is a keyframe only when the
  // report lacks the view shown.
  virtual void AcknowledgeViews(const std::vector<uint32_t>& stored_views) = 0;
  // Moves the rate target (kbit/s, > 0 and finite) from the next frame on:
  // the budget accrues at the new rate from now, the bits spent so far
  // stand. For a streaming sender whose link carries less than the stream.
  // kInvalidArgument for a stream made at fixed quality (target_kbps 0) or
  // a rate out of range; the stream's header (packet interval, knots) does
  // not change.
  virtual Status SetTargetKbps(double kbps) = 0;
};

}  // namespace knotcast

#endif  // KNOTCAST_ENCODER_H_
