#include "knotcast/encoder.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <deque>
#include <iterator>
#include <limits>
#include <numeric>
#include <optional>
#include <string>
#include <opencv2/core.hpp>

#include "knot_coding.h"
#include "knotcast.pb.h"
#include "knotcast/container.h"
#include "knotcast/rbf.h"
#include "receiver_state.h"
#include "still_image.h"
#include "warp.h"

namespace knotcast {

const char* KeyframeReasonName(KeyframeReason r) {
  switch (r) {
    case KeyframeReason::kNone: return "none";
    case KeyframeReason::kFirst: return "first";
    case KeyframeReason::kSceneCut: return "scene-cut";
    case KeyframeReason::kTrackingLost: return "tracking-lost";
    case KeyframeReason::kRefresh: return "refresh";
    case KeyframeReason::kRequested: return "requested";
  }
  return "?";
}

namespace {

// The analysis error samples every step-th pixel of every step-th row: 2 up
// to 263 pixels on the short side, coarser above (about 88 samples across,
// some 10^4 in all: what a mean error and a six-number tone fit need, and
// no more work at 1080p than at 240p).
int AnalysisStep(int width, int height) { return std::max(2, std::min(width, height) / 88); }
// A knot is held when holding it is this much better than moving it, and its
// triangles are sampled on a grid about this many samples across the picture.
constexpr double kGateMargin = 0.97;
constexpr int kGateSamplesAcross = 100;
// knot_rd_lambda weighs a bit against the error summed over the pixels of a
// picture this size (240x176). The knot search's sums, over a grid of
// samples in a picture of another size, are scaled to it, so that a lambda
// buys the same share of the picture at every size: at 720x528 a sample
// every 5 pixels counted alone made a bit weigh 2.8 times as much, and the
// knots held where the face moved.
constexpr double kRdReferencePixels = 240.0 * 176.0;
// The factor that takes the knot search's error sums (one sample every
// `grid` pixels each way) to kRdReferencePixels' scale.
double RdErrorScale(int width, int height, int grid) {
  return double(grid) * grid * kRdReferencePixels / (double(width) * height);
}
// A new tone is sent when it lowers the mean absolute error of the picture
// by at least this much (grey levels, on the samples it was fitted to).
constexpr double kToneWorthGrey = 0.5;
// A budget of this many bits a pixel a second or more is ample (240x176 at
// 8 kbit/s: 0.19): refreshes come more often, with smaller pictures.
constexpr double kAmpleBitsPerPixel = 0.2;
// The knots' ceiling (EncoderConfig::knot_bits_per_frame) is held over the
// records of about this many seconds.
constexpr double kKnotCostWindowS = 2.0;

// Copies the frame's rows into `out`, a picture of its size.
void CopyFrame(const FrameView& frame, Image* out) {
  for (int y = 0; y < frame.height; ++y)
    std::memcpy(out->row(y), frame.data + y * frame.stride, static_cast<size_t>(frame.width) * 3);
}

Image ImageOf(const FrameView& frame) {
  Image out(frame.width, frame.height);
  CopyFrame(frame, &out);
  return out;
}

// Mean absolute difference over all channels on a sparse grid, grey levels.
double MeanAbsError(const Image& a, const FrameView& b, int step) {
  uint64_t sum = 0, n = 0;
  for (int y = 0; y < a.height; y += step) {
    const uint8_t* p = a.row(y);
    const uint8_t* q = b.data + y * b.stride;
    for (int x = 0; x < a.width * 3; x += 3 * step) {
      sum += std::abs(p[x] - q[x]) + std::abs(p[x + 1] - q[x + 1]) + std::abs(p[x + 2] - q[x + 2]);
      n += 3;
    }
  }
  return n ? double(sum) / n : 0.0;
}

// The tone that takes the picture shown (itself `shown` of the warped view)
// to the frame, per channel by least squares on a sparse grid, refitted
// without the worst quarter of the samples (what moved or was never seen),
// composed with the tone shown and quantised. Also the mean absolute error
// of the kept samples before and after.
struct ToneFit {
  Tone tone;
  double before = 0, after = 0;
};
ToneFit FitTone(const Image& picture, const FrameView& frame, int step, const Tone& shown) {
  ToneFit fit{};
  std::vector<uint8_t> a, b;
  std::vector<int> r;
  const size_t most = size_t((picture.height + step - 1) / step) * size_t((picture.width + step - 1) / step);
  a.reserve(most), b.reserve(most), r.reserve(most);
  for (int c = 0; c < 3; ++c) {
    a.clear(), b.clear();
    for (int y = 0; y < picture.height; y += step) {
      const uint8_t* p = picture.row(y);
      const uint8_t* q = frame.data + y * frame.stride;
      for (int x = 0; x < picture.width; x += step) a.push_back(p[3 * x + c]), b.push_back(q[3 * x + c]);
    }
    const size_t n = a.size();
    std::vector<uint8_t> use(n, 1);
    double g = 1, o = 0;
    for (int pass = 0; pass < 2; ++pass) {
      double sa = 0, sb = 0, saa = 0, sab = 0, k = 0;
      for (size_t i = 0; i < n; ++i)
        if (use[i]) sa += a[i], sb += b[i], saa += double(a[i]) * a[i], sab += double(a[i]) * b[i], ++k;
      const double var = saa - sa * sa / std::max(k, 1.0);
      g = var > 1e-6 * std::max(k, 1.0) ? (sab - sa * sb / k) / var : 1.0;
      o = k > 0 ? (sb - g * sa) / k : 0.0;
      if (pass == 1) break;
      // The residuals' upper quartile, by a histogram (they are whole grey levels, clamped).
      constexpr int kMaxResidual = 1023;
      r.resize(n);
      std::array<uint32_t, kMaxResidual + 1> count{};
      for (size_t i = 0; i < n; ++i) {
        r[i] = std::min(kMaxResidual, int(std::abs(b[i] - (g * a[i] + o)) + 0.5));
        ++count[r[i]];
      }
      int cut = 0;
      for (size_t below = 0; cut < kMaxResidual; ++cut) {
        below += count[cut];
        if (below > (3 * n) / 4) break;
      }
      for (size_t i = 0; i < n; ++i) use[i] = r[i] <= cut;
    }
    // Composed with the tone shown: frame ~ g (g1 w + o1) + o.
    const double g1 = (128.0 + shown.gain[c]) / 128.0, o1 = shown.offset[c];
    fit.tone.gain[c] = static_cast<int32_t>(std::clamp(std::lround((g * g1 - 1.0) * 128.0), -long(kMaxToneGain), long(kMaxToneGain)));
    fit.tone.offset[c] = static_cast<int32_t>(std::clamp(std::lround(g * o1 + o), -long(kMaxToneOffset), long(kMaxToneOffset)));
    // The errors on the kept samples, of the picture shown and of the new tone applied to the view.
    const double gq = (128.0 + fit.tone.gain[c]) / 128.0;
    double eb = 0, ea = 0, k = 0;
    for (size_t i = 0; i < n; ++i) {
      if (!use[i]) continue;
      const double w = (a[i] - o1) / g1;  // the untoned view
      eb += std::abs(b[i] - a[i]);
      ea += std::abs(b[i] - std::clamp(gq * w + fit.tone.offset[c], 0.0, 255.0));
      ++k;
    }
    fit.before += k > 0 ? eb / k / 3 : 0;
    fit.after += k > 0 ? ea / k / 3 : 0;
  }
  return fit;
}

int32_t QuantiseCoordinate(float v, int32_t limit) {
  if (!std::isfinite(v)) return 0;
  const double q = std::round(double(v) * kSubpixel);
  return static_cast<int32_t>(std::clamp(q, 0.0, double(limit)));
}

// Steps of `delta` (1/8 pixel) with a dead zone: a knot moves only once it is
// three quarters of a step away, so tracking jitter costs no bits.
int32_t QuantiseMotion(int32_t delta, int step) {
  const int32_t mag = std::abs(delta);
  const int32_t q = (4 * mag + step) / (4 * step);  // floor(mag/step + 1/4)
  return delta < 0 ? -q : q;
}

// Below about 24 kbit/s the knots cost much of the stream, and sending them
// about eight times a second, in-betweened, costs little picture (FINDINGS.md).
// Below 6 kbit/s eight a second alone would take most of the budget (about
// 3 kbit/s on the development clips), so five.
int AutoPacketInterval(const EncoderConfig& c) {
  if (c.target_kbps <= 0 || c.target_kbps >= 24) return 1;
  const double per_second = c.target_kbps < 6 ? 5.0 : 8.0;
  return std::clamp(static_cast<int>(std::lround(c.stream.fps() / per_second)), 1, 8);
}

class EncoderImpl final : public Encoder {
 public:
  EncoderImpl(const EncoderConfig& c, KnotSource* s)
      : config_(c), source_(s), receiver_(c.stream, DecoderConfig{}), framing_(c.stream) {
    const StreamInfo& st = c.stream;
    fps_ = st.fps();
    base_step_ = c.quant_step > 0 ? c.quant_step : DefaultKnotStep(st.width, st.height);
    quant_step_ = base_step_;
    knot_lambda_ = c.knot_rd_lambda;
    packet_interval_ = PacketInterval(c);
    // A generous budget refreshes more often with smaller pictures: past
    // kAmpleBitsPerPixel the update spacing and the seconds of budget a
    // keyframe after the first takes shrink with the rate, to half at twice
    // that. A warp drifts from its view within a second or two whatever the
    // rate, and a bigger picture does not help the frames after it
    // (megacrop240 at 16 kbit/s: 1.7 s of 8 grey levels of error before the
    // first update). The first keyframe keeps its share: updates are never
    // of a higher quality than it, and a static scene lives on it (vtest240
    // at 16 kbit/s: SSIM 0.823 instead of 0.902 with it halved too).
    const double bits_per_pixel_s = c.target_kbps * 1000.0 / (double(st.width) * st.height);
    const double ample = c.target_kbps > 0 ? std::clamp(bits_per_pixel_s / kAmpleBitsPerPixel, 1.0, 2.0) : 1.0;
    update_interval_s_ = c.min_update_interval_s / ample;
    keyframe_budget_s_ = c.min_keyframe_interval_s / ample;
    slot_shown_.assign(receiver_.view_memory(), 0);
    view_face_.assign(receiver_.view_memory(), {});
    // The container header is paid for before the first frame.
    bits_spent_ = 8.0 * (4 + FramedPacketSize(EncodeStreamHeader(st).size()));
  }

  Result<std::vector<EncodedFrame>> Encode(const FrameView& frame) override;
  Result<std::vector<EncodedFrame>> Flush() override;
  const Image& reconstruction() const override { return receiver_.picture(); }  // renders on first use
  void RequestKnotRefresh() override { refresh_requested_ = true; }
  void RequestKeyframe() override { keyframe_requested_ = true; }
  void AcknowledgeViews(const std::vector<uint32_t>& stored) override { acked_views_ = stored; }
  Status SetTargetKbps(double kbps) override {
    if (config_.target_kbps <= 0) return InvalidArgument("a stream at fixed quality has no rate target");
    if (!(kbps > 0 && kbps < 1e6)) return InvalidArgument("target kbps out of range");
    const double now = frame_index_ / fps_;
    budget_base_bits_ = BudgetTo(now);
    budget_base_s_ = now;
    config_.target_kbps = kbps;
    return Status::Ok();
  }
  // Whether the receiver holds stored view `slot` as the encoder stored it
  // (always, until a receiver reports what it holds).
  bool ReceiverHolds(uint32_t slot) const {
    if (!acked_views_) return true;
    const std::vector<uint32_t>& mine = receiver_.stored_at();
    return slot < acked_views_->size() && slot < mine.size() && mine[slot] != 0 && (*acked_views_)[slot] == mine[slot];
  }

 private:
  // Whether the frame whose SmallGrey is `grey` cuts from the one before; it becomes the one before.
  bool SceneCut(cv::Mat grey);
  // Encode() of a frame whose cut it has decided.
  Result<std::vector<EncodedFrame>> EncodeFrame(const FrameView& frame, bool cut);
  Result<std::vector<uint8_t>> MakeKeyframe(const FrameView& frame, const KnotSet& knots, bool first);
  // Bytes a new picture may take now: what the budget holds one interval
  // ahead, less what the knots will need and `other_bytes`.
  size_t PictureBudget(double interval_s, size_t other_bytes) const;
  // A view update for this frame, or an empty packet when the knots of this
  // frame would be refused (a keyframe is due instead).
  Result<std::vector<uint8_t>> MakeViewUpdate(const FrameView& frame, const KnotSet& knots);
  std::vector<uint8_t> MakeMotion(const KnotSet& knots, uint32_t span, bool refresh, Motion* chosen);
  Status Emit(const std::vector<uint8_t>& packet, KeyframeReason reason, const FrameView& frame,
              std::vector<EncodedFrame>* out, bool view_update = false);
  // With `refresh_growth` > 0 a refresh is wanted because the error grew by
  // that much: the span switches to a stored view only if it undoes half of
  // the growth (else a view update follows).
  Status EmitSpan(std::vector<EncodedFrame>* out, double refresh_growth = 0);
  void HoldFrame(const FrameView& frame, KnotSet knots);  // the frame waits for the end of its span
  // A cut or lost tracking, to a scene a stored view shows well: the source
  // relocates that view's knots in the frame and a knot refresh naming the
  // view is sent instead of a keyframe. Whether it was; `relocated` when the
  // source's knots were moved although it was not.
  Result<bool> ReuseView(const FrameView& frame, std::vector<EncodedFrame>* out, bool* relocated);
  // At a cut: what was shown before it, for ReturnBeforeCut.
  void RememberBeforeCut();
  // Whether a cut or lost tracking should hold the picture instead of
  // making a new one now (a cut storm running away with the rate).
  bool HoldNewPicture() const;
  // A cut soon (keyframe_budget_s_) after another, back to the scene before
  // that one: its view is shown again, its knots found in the frame from
  // the picture the receiver showed before the cut, with a knot refresh
  // instead of a keyframe. A one-frame glitch or flash then costs one
  // keyframe, not two. Whether it was; `relocated` as for ReuseView.
  Result<bool> ReturnBeforeCut(const FrameView& frame, std::vector<EncodedFrame>* out, bool* relocated);
  // Shows stored view `slot` at the knots `set` (its tracked knots, in its
  // order) with a knot refresh, when at most 1/lost_share of them were not
  // found and it warps to `frame` with an analysis error of at most `limit`.
  // Whether it did.
  Result<bool> ShowStoredView(uint32_t slot, const KnotSet& set, const FrameView& frame, double limit, int lost_share,
                              std::vector<EncodedFrame>* out);
  // No keyframe storms: tracking lost sooner than keyframe_budget_s_ after
  // the last keyframe keeps the view shown (a keyframe that soon would
  // spend budget the stream does not have), its knots where the tracker's
  // repairs put them or, when the tracker started a new set, found again in
  // the frame from the view's picture. Refreshes go on as the budget
  // allows, and the keyframe skipped may become an update in debt once the
  // error has grown by refresh_error and the updates' spacing has passed
  // (keyframe_skipped_). Knots the receiver refused are found again from the
  // view's picture too. False when a keyframe is due after all: the floor has
  // passed, or the view's knots cannot be found (`relocated` then says the
  // source's knots were moved); an error when the source fails otherwise.
  Result<bool> KeepViewThroughLoss(const FrameView& frame, bool new_set, KnotSet* set, bool* relocated);
  bool ChooseSteps(const FrameView& target, bool refresh, Motion* motion);
  std::vector<uint8_t> MotionRecord(const Motion& m, bool refresh) const;
  static std::vector<uint8_t> MotionRecord(const std::vector<uint8_t>& coded, bool refresh);
  // A refresh names its view outright: a receiver that lost a switch is put right by it.
  std::vector<uint8_t> CodeMotion(const Motion& m, bool refresh = false) const {
    return EncodeMotion(m, kBitstreamVersion, refresh ? uint32_t(kMaxViews) : shown_view_, config_.stream.packet_interval);
  }
  // The slot a new view goes in (view memory): an empty one, else the one
  // shown least recently, views of other knots first; with `new_knots` (a
  // keyframe) every view counts as one of other knots.
  uint32_t NewSlot(bool new_knots) const;
  // The stored view of the same knots (other than the one shown) that warps
  // best to `target` at these knots (pixels, border knots first), among the
  // view_candidates nearest them in configuration; id -1 when there is none.
  struct ViewChoice {
    int id = -1;
    double error = 0, shown_error = 0;  // mean absolute warp error of it and of the view shown
  };
  ViewChoice ChooseView(const std::vector<Knot>& knots, const FrameView& target);
  // The stored views' ranks for ViewRanking::kRbf: the learned map's score of each slot.
  std::vector<double> RbfScores(const std::vector<double>& configuration) const;
  bool CanSwitch() const;  // the memory holds another view of the knots shown
  // Stored view `id` is another view of the knots shown, which the receiver holds.
  bool Switchable(uint32_t id) const {
    return id != receiver_.view_id() && receiver_.CanSwitchTo(id) && ReceiverHolds(id);
  }

  struct Held {  // a frame waiting for the end of its span
    Image image;
    KnotSet knots;
  };
  double Budget(double seconds) const { return config_.target_kbps * 1000.0 * seconds; }
  // The whole budget from the stream's start to `time` (seconds): at the
  // target rate throughout, unless SetTargetKbps moved it (then exactly
  // Budget(time), as budget_base_ are 0).
  double BudgetTo(double time) const { return budget_base_bits_ + Budget(time - budget_base_s_); }
  double budget_base_bits_ = 0, budget_base_s_ = 0;  // the budget at the last change of target, and its time
  // Seconds of budget spent beyond the budget up to `now` (seconds); below 0 while under it.
  double DebtSeconds(double now) const { return (bits_spent_ - BudgetTo(now)) / std::max(Budget(1.0), 1.0); }
  // The share of the budget up to `now` (seconds) not spent yet; 0 without a target rate.
  double Unspent(double now) const {
    return config_.target_kbps > 0 ? 1.0 - bits_spent_ / std::max(BudgetTo(now), 1.0) : 0.0;
  }
  // Whether refreshes within a shot are view updates: not with periodic knot
  // refreshes, which could not repair a receiver that lost one.
  bool UpdatesOn() const { return config_.view_updates && config_.knot_refresh_s <= 0; }
  // Refreshes come no closer than this, seconds: view updates' spacing, or keyframes'.
  double RefreshSpacing() const { return UpdatesOn() ? update_interval_s_ : config_.min_keyframe_interval_s; }
  // Seconds of the stream after `now` by its expected duration (0 at the
  // last frame); infinite when that is unknown (live) or passed by more than
  // a second (the guess was wrong).
  double SecondsLeft(double now) const {
    const double left = config_.expected_duration_s - now;
    return config_.expected_duration_s > 0 && left > -1.0 ? std::max(left, 0.0) : std::numeric_limits<double>::infinity();
  }
  void AdaptStep();

  EncoderConfig config_;
  KnotSource* source_;
  mutable ReceiverState receiver_;  // reconstruction() renders lazily
  double fps_;
  int base_step_;   // the knot step for the frame size; rate control moves quant_step_ from it
  int quant_step_;
  double motion_bits_ = 0;     // parameter bits since the last keyframe
  uint32_t motion_frames_ = 0;
  double motion_share_ = 0.3;  // parameter bits' share of the budget, as last measured
  // The knots' weight on their bits, and what they cost since the stream
  // began (EncoderConfig::knot_bits_per_frame).
  double knot_lambda_ = 0;
  std::deque<double> recent_knot_bits_;  // per knot or empty record, the last kKnotCostWindowS
  double knot_bits_total_ = 0;           // and since the stream began
  uint64_t knot_frames_total_ = 0;
  void AdaptKnotLambda();
  uint32_t frame_index_ = 0;
  uint32_t generation_ = 0;
  std::vector<size_t> order_;  // stream order of tracked knots -> index in the KnotSet
  // Which of a view's tracked knots (stream order) were seeded on a face, per
  // slot (empty: not known), and those of the keyframe being made.
  std::vector<std::vector<uint8_t>> view_face_;
  std::vector<uint8_t> keyframe_face_;
  cv::Mat prev_small_;
  cv::Mat prev_small_before_;  // the frame before's
  // A cut frame waiting for the next (packet intervals of 2 and more): a
  // cut, or a frame unlike both neighbours.
  bool cut_pending_ = false;
  Image pending_frame_;
  cv::Mat pending_before_small_;  // SmallGrey of the frame before it
  // The scene shown before the last cut, for a cut back to it soon after
  // (a flash, a glitched frame, a hand across the lens).
  struct BeforeCut {
    int slot = -1;           // the view shown, or -1: none
    uint32_t stored_at = 0;  // receiver_.stored_at() of that slot then (the same view still)
    uint32_t frame = 0;      // the cut
    double error = 0;        // the analysis error then
    cv::Mat small;           // the last frame before the cut, SmallGrey
    Image picture;           // what the receiver showed then
    std::vector<Knot> knots; // the view's tracked knots in that picture, pixels
  };
  BeforeCut before_cut_;
  double bits_spent_ = 0;
  uint32_t last_keyframe_ = 0;
  uint32_t last_picture_ = 0;  // the last keyframe's frame (a new picture; not an update or a reuse)
  bool keyframe_skipped_ = false;  // a keyframe for lost tracking was skipped since the last picture
  // A new view that a cut or lost tracking asked for, held back while the
  // budget is deep in debt (HoldNewPicture): it comes as soon as allowed,
  // and the picture holds until then.
  KeyframeReason held_reason_ = KeyframeReason::kNone;
  uint32_t views_ = 0;  // keyframes and view updates so far
  size_t last_keyframe_bytes_ = 0;
  size_t last_update_bytes_ = 0;  // of the last view update; 0 before the first
  uint32_t updates_since_key_ = 0;
  int update_quality_ = 0;        // where the last update's quality search ended; 0: none yet
  // Where the last search one scale finer than the keyframe ended, and at
  // which scale; 0: none yet.
  int finer_update_quality_ = 0, finer_update_scale_ = 0;
  double keyframe_error_ = 0;
  double last_error_ = 0;
  PictureHint picture_hint_;  // where the last keyframe's search ended: the next starts there
  int picture_scale_ = 1;     // the scale of the last keyframe's or view update's picture
  int packet_interval_ = 1;
  double update_interval_s_ = 1;  // view updates no closer than this, and the budget one may take
  double keyframe_budget_s_ = 2;  // seconds of budget a keyframe after the first may take
  std::vector<Held> held_;
  std::vector<Image> spare_images_;  // pictures of spans sent, reused: a fresh one a frame costs page faults
  bool force_keyframe_ = false;  // the last knots were refused: start a new view
  bool refresh_requested_ = false;
  bool keyframe_requested_ = false;
  std::optional<std::vector<uint32_t>> acked_views_;  // the last receiver report, per slot
  uint32_t last_knot_refresh_ = 0;  // frame of the last keyframe or knot refresh
  std::vector<std::vector<uint32_t>> incident_;  // per knot of the view, the mesh's triangles that touch it
  MeshErrorMemo search_errors_;  // the knot search's measurements, for one target
  Image toned_view_;             // the view shown in the tone of the packet searched for
  MotionReference reference_;  // what the knot packet being made predicts from
  std::optional<Tone> pending_tone_;  // the next knot packet sets this tone
  uint32_t shown_view_ = 0;    // the view the receiver shows before the packet being made
  bool switch_tried_ = false;  // a wanted refresh tried a switch and found none: the next is an update
  bool last_span_switched_ = false;
  // What the RBF ranking learns from: the configurations at which the warp
  // error chose a view (slot), the last kMaxChoiceExamples, of the knots shown.
  struct ChoiceExample {
    std::vector<double> configuration;
    uint32_t slot;
  };
  std::vector<ChoiceExample> choice_examples_;
  std::vector<uint64_t> slot_shown_;  // per slot of the view memory, when it was last shown (records emitted)
  uint64_t records_ = 0;              // records emitted
  RecordFraming framing_;      // what each record costs in a .kc file
};

// At each new view, the knot step follows what the knots cost since the last
// one: coarser when they take more than their share of the budget, finer
// again (never finer than the base step) when they take little.
void EncoderImpl::AdaptStep() {
  const double seconds = motion_frames_ / fps_;
  if (config_.target_kbps > 0 && seconds >= 1.0) {
    motion_share_ = std::clamp(motion_bits_ / seconds / Budget(1.0), 0.05, 0.8);
    if (config_.quant_step == 0) {
      constexpr double kHigh = 0.35, kLow = 0.15;
      const int max_step = std::min(int(kMaxQuantStep), 4 * base_step_);
      if (motion_share_ > kHigh) quant_step_ = std::min(max_step, std::max(quant_step_ + 1, quant_step_ * 3 / 2));
      else if (motion_share_ < kLow) quant_step_ = std::max(base_step_, quant_step_ * 4 / 5);
    }
  }
  motion_bits_ = 0;
  motion_frames_ = 0;
}

// After each span: the weight follows what the knots of the last
// kKnotCostWindowS cost against the ceiling, at most 10 % a span (faster
// swings cost picture: megacrop240 at 25 % fell below the simple coder's
// SSIM). The stream's mean since its start as the measure would wind the
// weight up: it stays high for seconds after a costly start is paid for.
void EncoderImpl::AdaptKnotLambda() {
  const double ceiling = config_.knot_bits_per_frame, floor = config_.knot_rd_lambda;
  if (!(ceiling > 0) || !(floor > 0) || recent_knot_bits_.empty()) return;
  double bits = 0;
  for (double b : recent_knot_bits_) bits += b;
  // With the stream's length known, the window aims at what is left of the
  // ceiling over what is left of the stream (within half and 1.5 times it).
  double aim = ceiling;
  const double left_s = SecondsLeft((frame_index_ + 1) / fps_);
  if (std::isfinite(left_s)) {
    const double left = std::max(1.0, left_s * fps_), done = double(knot_frames_total_);
    aim = std::clamp((ceiling * (done + left) - knot_bits_total_) / left, 0.5 * ceiling, 1.5 * ceiling);
  }
  const double ratio = bits / double(recent_knot_bits_.size()) / aim;
  knot_lambda_ = std::clamp(knot_lambda_ * std::clamp(ratio, 0.9, 1.1), floor, kMaxKnotLambdaRise * floor);
}

namespace {

// What the scene-cut measure compares: the picture at 1/8 scale in grey,
// each pixel the mean of an 8x8 block (what is left at the right and bottom
// edges is not looked at), grey by BT.601 weights.
cv::Mat SmallGrey(const FrameView& f) {
  constexpr int kBlock = 8;
  const int w = std::max(1, f.width / kBlock), h = std::max(1, f.height / kBlock);
  const int bw = std::min(kBlock, f.width), bh = std::min(kBlock, f.height);
  const size_t row_bytes = size_t(w) * bw * 3;
  cv::Mat grey(h, w, CV_8U);
  // The block's rows are summed byte by byte first (a loop the compiler
  // vectorises), then each block's columns: the same sums as pixel by pixel.
  std::vector<uint16_t> column(row_bytes);
  for (int y = 0; y < h; ++y) {
    std::fill(column.begin(), column.end(), uint16_t{0});
    for (int r = 0; r < bh; ++r) {
      const uint8_t* row = f.data + size_t(y * bh + r) * f.stride;
      for (size_t i = 0; i < row_bytes; ++i) column[i] = uint16_t(column[i] + row[i]);
    }
    uint8_t* out = grey.ptr<uint8_t>(y);
    const uint32_t area = uint32_t(bw * bh);
    for (int x = 0; x < w; ++x) {
      const uint16_t* p = column.data() + size_t(x) * bw * 3;
      uint32_t b = 0, g = 0, red = 0;
      for (int k = 0; k < bw; ++k) b += p[3 * k], g += p[3 * k + 1], red += p[3 * k + 2];
      // 0.114 B + 0.587 G + 0.299 R in 1/256ths, over the block's area.
      const uint64_t v = 29ull * b + 150ull * g + 77ull * red;
      out[x] = static_cast<uint8_t>(std::min<uint64_t>(255, (v + 128ull * area) / (256ull * area)));
    }
  }
  return grey;
}

// Their mean absolute difference, grey levels.
double SceneChange(const cv::Mat& a, const cv::Mat& b) { return cv::mean(cv::abs(a - b) + cv::abs(b - a))[0]; }

// Mean absolute error of `view` warped to `knots` (pixels) against `target`, on the analysis grid.
double WarpErrorAt(const View& view, const std::vector<Knot>& knots, const FrameView& target) {
  const int grid = AnalysisStep(target.width, target.height);
  return MeasureWarpError(view.image, view.knots_px, knots, view.mesh, target, grid).mean();
}

}  // namespace

bool EncoderImpl::SceneCut(cv::Mat grey) {
  const bool cut = !prev_small_.empty() && SceneChange(grey, prev_small_) > config_.scene_cut_threshold;
  prev_small_before_ = std::move(prev_small_);
  prev_small_ = std::move(grey);
  return cut;
}

Result<std::vector<uint8_t>> EncoderImpl::MakeKeyframe(const FrameView& frame, const KnotSet& set, bool first) {
  const StreamInfo& st = config_.stream;
  const int32_t lx = (st.width - 1) * kSubpixel, ly = (st.height - 1) * kSubpixel;
  std::vector<IntPoint> q(set.knots.size());
  for (size_t i = 0; i < q.size(); ++i)
    q[i] = IntPoint{QuantiseCoordinate(set.knots[i].x, lx), QuantiseCoordinate(set.knots[i].y, ly)};
  order_.resize(q.size());
  std::iota(order_.begin(), order_.end(), size_t{0});
  std::stable_sort(order_.begin(), order_.end(),
                   [&](size_t a, size_t b) { return q[a].y != q[b].y ? q[a].y < q[b].y : q[a].x < q[b].x; });
  std::vector<IntPoint> sorted(q.size());
  for (size_t i = 0; i < q.size(); ++i) sorted[i] = q[order_[i]];
  keyframe_face_.clear();
  if (set.on_face.size() == q.size())
    for (size_t i = 0; i < q.size(); ++i) keyframe_face_.push_back(set.on_face[order_[i]] != 0);

  const Image picture = ImageOf(frame);

  wire::Packet packet;
  wire::Keyframe* kf = packet.mutable_keyframe();
  kf->set_view_id(NewSlot(true));
  kf->set_border_per_edge(static_cast<uint32_t>(config_.border_per_edge));
  kf->set_knot_count(static_cast<uint32_t>(sorted.size()));
  const std::vector<uint8_t> knot_bytes = EncodeViewKnots(sorted, lx, ly, kBitstreamVersion);
  kf->set_knots(knot_bytes.data(), knot_bytes.size());
  AdaptStep();
  kf->set_quant_step(static_cast<uint32_t>(quant_step_));
  const StillCodec codec = static_cast<StillCodec>(config_.keyframe_codec);
  kf->set_image_codec(static_cast<uint32_t>(codec));

  Result<CodedPicture> image = CodedPicture();
  if (config_.target_kbps <= 0) {
    auto full = EncodeStill(picture, config_.keyframe_quality, codec);
    if (!full.ok()) return full.status();
    image = CodedPicture{std::move(full.value()), 1, config_.keyframe_quality};
  } else {
    image = EncodePicture(picture, PictureBudget(first ? config_.first_keyframe_seconds : keyframe_budget_s_, knot_bytes.size() + 16), &picture_hint_, codec);
  }
  if (!image.ok()) return image.status();
  kf->set_image(image->bytes.data(), image->bytes.size());
  if (image->scale > 1) kf->set_image_scale(static_cast<uint32_t>(image->scale));
  picture_scale_ = image->scale;
  std::string bytes = packet.SerializeAsString();
  return std::vector<uint8_t>(bytes.begin(), bytes.end());
}

// PictureBudget's floor shrinks past this many seconds of budget in debt,
// to kMinFloorShare of itself at twice that.
constexpr double kDebtFloorFromS = 2.0;
constexpr double kMinFloorShare = 0.25;

size_t EncoderImpl::PictureBudget(double interval, size_t other_bytes) const {
  // The picture may take what the budget holds one refresh interval ahead
  // (the first one borrows a few seconds), less what the knots will need.
  // It never borrows beyond the end of a stream of known length.
  const double now = (frame_index_ + 1) / fps_;
  const double left = SecondsLeft(now);
  // A view that is likely the last (less left than one and a half times
  // the views' spacing so far, or two intervals) may take half of what is
  // left beyond its interval: the other half stays for a refresh, where
  // taking it all left strong motion at the end of a clip unrefreshed
  // (megacrop240: 15-17 grey levels of error over its last second).
  const double spacing = views_ > 0 ? now / views_ : 0.0;
  const bool last_view = left < std::max(2 * config_.min_keyframe_interval_s, 1.5 * spacing);
  const double ahead = std::min(interval, left) + (last_view ? 0.5 * std::max(0.0, left - interval) : 0.0);
  const double motion_reserve = motion_share_ * Budget(ahead);
  const double avail_bits = BudgetTo(now + ahead) - bits_spent_ - motion_reserve - 8.0 * other_bytes;
  // However overspent the stream is, a new view gets at least a fair share
  // of one interval's budget (of what is left, near the end): the frames
  // after it repay the debt, because refreshes wait until the budget is
  // positive again. Only cuts come faster than they can repay (a glitched
  // frame is two cuts): past kDebtFloorFromS seconds of budget in debt the
  // share shrinks, to kMinFloorShare at twice that (Megamind_bugy.avi at 8
  // kbit/s: 11.65 -> 9.56 kbit/s; no dev clip's keyframe comes over 1.9 s in
  // debt).
  const double debt_s = DebtSeconds(now);
  const double share = std::clamp(1.0 - (debt_s - kDebtFloorFromS) / kDebtFloorFromS, kMinFloorShare, 1.0);
  const double floor_bits = 0.5 * share * Budget(std::min(interval, std::max(left, 0.5)));
  return static_cast<size_t>(std::max(std::max(avail_bits, floor_bits) / 8.0, 64.0));
}

Result<std::vector<uint8_t>> EncoderImpl::MakeViewUpdate(const FrameView& frame, const KnotSet& set) {
  shown_view_ = receiver_.view_id();
  Motion motion;
  const std::vector<uint8_t> record = MakeMotion(set, 1, false, &motion);
  // The picture the receiver will predict from: the view warped to this frame's knots.
  ReceiverState trial = receiver_;
  if (!trial.Apply(record.data(), record.size()).ok()) return std::vector<uint8_t>();
  // The picture the receiver will predict from, the frame, and another
  // stored view of these knots that may hold what the view shown lacks (an
  // open mouth, closed eyes): the one that warps best to the frame is a
  // second reference, block by block.
  int extra_id = -1;
  {
    // (The trial shows the same view and holds the same memory as the receiver.)
    const std::vector<Knot> knots = trial.SpanEndPx();
    double best = 0;
    for (uint32_t id = 0; id < trial.view_memory(); ++id) {
      // (A view whose mesh folds past the drawing cap at these knots would
      // make the receiver refuse the update.)
      if (!Switchable(id) || !trial.DrawableAtKnots(id)) continue;
      const double e = WarpErrorAt(*trial.stored_view(id), knots, frame);
      if (extra_id < 0 || e < best) best = e, extra_id = static_cast<int>(id);
    }
  }
  const Image shown = trial.picture();
  const Image extra_full = extra_id >= 0 ? trial.DrawStored(static_cast<uint32_t>(extra_id)) : Image();
  const Image target_full = ImageOf(frame);
  const std::vector<uint8_t> coded_motion = CodeMotion(motion);
  // The quality of the last keyframe (an update restores the picture to what
  // a view looked like: measured better than spending the whole budget on
  // fewer, larger updates), or the highest below it that fits the budget, in
  // a few encodes.
  const size_t budget =
      config_.target_kbps <= 0 ? SIZE_MAX : PictureBudget(update_interval_s_, coded_motion.size() + 24);
  const int ceiling = config_.target_kbps <= 0 ? config_.keyframe_quality
                                               : std::clamp(picture_hint_.quality > 0 ? picture_hint_.quality : 40, 1, 100);
  // Above it as far as the stream is under its budget (a still scene at a
  // generous rate), or the bits would go unspent: 30 steps of quality per
  // 10 % unspent beyond the first 5 %. (Half that left a well-warped clip
  // 11 % under 16 kbit/s once the knot search fitted its views better.)
  const double unspent = Unspent((frame_index_ + 1) / fps_);
  const int above = static_cast<int>(std::lround(300.0 * std::max(0.0, unspent - 0.05)));
  struct Trial {
    InterPicture picture;
    int quality = 0;
    int scale = 1;
    Image reference;            // the picture shown, at `scale`
    std::vector<Image> extra;   // the extra reference, at `scale`
  };
  // What an update sends: the set-up goes out only where the receiver does
  // not hold it (one per picture size: with the scale).
  const auto bytes_sent = [&](const InterPicture& p) {
    return p.frame.size() + (p.setup != receiver_.update_setup() ? p.setup.size() : 0);
  };
  // One update at `scale`: the highest quality that fits the budget, in at
  // most `probes` encodes from `start_quality`.
  const auto code_at = [&](int scale, int start_quality, int probes) -> Result<Trial> {
    Trial out;
    out.scale = scale;
    out.reference = Shrink(shown, scale);
    if (extra_id >= 0) out.extra.push_back(Shrink(extra_full, scale));
    const Image& reference = out.reference;
    const std::vector<Image>& extra = out.extra;
    const Image target = Shrink(target_full, scale);
    int lo = 0, hi = std::min(101, ceiling + 1 + above);  // fits at lo, does not at hi
    int q = std::clamp(start_quality, 1, hi - 1);
    for (int probe = 0; probe < probes && hi - lo > 1; ++probe) {
      auto coded = EncodeInter(reference, target, q, extra);
      if (!coded.ok()) return coded.status();
      if (bytes_sent(coded.value()) <= budget || q == 1) {
        lo = q, out.picture = std::move(coded.value());
        q = std::min(hi - 1, q + std::max(2, (hi - q) / 2));
      } else {
        hi = q;
        q = std::max(lo + 1, std::min(q - 4, lo > 0 ? (lo + q) / 2 : q * 2 / 3));
      }
      if (q <= lo || q >= hi) break;
    }
    if (lo == 0) {
      auto coded = EncodeInter(reference, target, 1, extra);
      if (!coded.ok()) return coded.status();
      out.picture = std::move(coded.value()), lo = 1;
    }
    out.quality = lo;
    return out;
  };
  // At the last keyframe's scale: where the budget made the views small, a
  // full-size update would cost what a small one does not need. But an
  // update predicts from what the receiver shows, so where the scene holds
  // still it can afford a finer scale than a keyframe could, and a picture
  // coded small stays that blurred for the whole shot otherwise (vtest240 at
  // 8 kbit/s: SSIM 0.805 held at scale 2, x264 0.898 at the same rate): one
  // scale finer is tried too, and the update that shows the frame better wins.
  const int base_scale = std::max(1, picture_hint_.scale);
  const int start = std::min(ceiling, update_quality_ > 0 ? std::max(update_quality_, ceiling - 10) : ceiling);
  auto chosen = code_at(base_scale, start, 4);
  if (!chosen.ok()) return chosen.status();
  if (base_scale > 1) {
    // Three encodes from where the last finer search ended, or from 15 below
    // the coarse quality (the finer picture has (s/(s-1))^2 the pixels; it
    // ended 7 to 29 below on the dev clips): an encode is 20-35 ms at these
    // sizes, and four from the ceiling added 10 % to the instructions of
    // encoding Megamind.avi at 8 kbit/s (8 % with three from here).
    const int finer_start = finer_update_scale_ == base_scale - 1 && finer_update_quality_ > 0
                                ? finer_update_quality_
                                : std::max(1, chosen->quality - 15);
    auto finer = code_at(base_scale - 1, finer_start, 3);
    if (!finer.ok()) return finer.status();
    finer_update_quality_ = finer->quality, finer_update_scale_ = base_scale - 1;
    const auto error_of = [&](const Trial& t) -> Result<double> {
      auto decoded = DecodeInter(t.picture.setup, t.picture.frame, t.reference, t.extra);
      if (!decoded.ok()) return decoded.status();
      return Dissimilarity(EnlargePicture(decoded.value(), target_full.width, target_full.height), target_full);
    };
    auto coarse_error = error_of(chosen.value());
    if (!coarse_error.ok()) return coarse_error.status();
    auto fine_error = error_of(finer.value());
    if (!fine_error.ok()) return fine_error.status();
    // Judged at equal cost: a picture's dissimilarity falls about as the
    // square root of its bytes at these rates, so e * sqrt(bytes) ranks two
    // pictures of different sizes (the finer one often fits the budget
    // better; without the weight it won by spending more).
    const size_t fine_bytes = bytes_sent(finer->picture), coarse_bytes = bytes_sent(chosen->picture);
    if (fine_bytes <= budget &&
        fine_error.value() * std::sqrt(double(fine_bytes)) < coarse_error.value() * std::sqrt(double(coarse_bytes)))
      chosen = std::move(finer);
  }
  const int scale = chosen->scale;
  InterPicture best = std::move(chosen->picture);
  if (scale == base_scale) update_quality_ = chosen->quality;
  wire::Packet packet;
  wire::ViewUpdate* u = packet.mutable_view_update();
  u->set_view_id(receiver_.view_id());
  const uint32_t slot = NewSlot(false);
  u->set_stored_as(slot);
  // What the map learned of the view the slot held no longer holds.
  choice_examples_.erase(std::remove_if(choice_examples_.begin(), choice_examples_.end(),
                                        [slot](const ChoiceExample& e) { return e.slot == slot; }),
                         choice_examples_.end());
  u->set_motion(coded_motion.data(), coded_motion.size());
  if (best.setup != receiver_.update_setup()) u->set_setup(best.setup.data(), best.setup.size());
  u->set_image(best.frame.data(), best.frame.size());
  if (extra_id >= 0) u->set_extra_reference(static_cast<uint32_t>(extra_id) + 1);
  if (scale > 1) u->set_image_scale(static_cast<uint32_t>(scale));
  picture_scale_ = scale;
  std::string bytes = packet.SerializeAsString();
  return std::vector<uint8_t>(bytes.begin(), bytes.end());
}

// Least-squares fit of d ~ t + L (p - centre) over the knots, refitted once
// without the knots that disagree most (a hand, a blinking eye).
bool FitAffine(const std::vector<IntPoint>& pos, const std::vector<IntPoint>& disp, IntPoint centre, double out[6]) {
  const size_t n = pos.size();
  if (n < 6) return false;
  std::vector<uint8_t> use(n, 1);
  for (int pass = 0; pass < 2; ++pass) {
    double a[3][3] = {}, bx[3] = {}, by[3] = {};
    for (size_t i = 0; i < n; ++i) {
      if (!use[i]) continue;
      const double v[3] = {1.0, double(pos[i].x - centre.x), double(pos[i].y - centre.y)};
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) a[r][c] += v[r] * v[c];
        bx[r] += v[r] * disp[i].x;
        by[r] += v[r] * disp[i].y;
      }
    }
    const cv::Matx33d m(a[0][0], a[0][1], a[0][2], a[1][0], a[1][1], a[1][2], a[2][0], a[2][1], a[2][2]);
    cv::Vec3d sx, sy;
    if (!cv::solve(m, cv::Vec3d(bx[0], bx[1], bx[2]), sx, cv::DECOMP_CHOLESKY) ||
        !cv::solve(m, cv::Vec3d(by[0], by[1], by[2]), sy, cv::DECOMP_CHOLESKY))
      return false;
    out[0] = sx[0], out[1] = sx[1], out[2] = sx[2], out[3] = sy[0], out[4] = sy[1], out[5] = sy[2];
    if (pass == 1) break;
    std::vector<double> err(n);
    for (size_t i = 0; i < n; ++i) {
      const double rx = pos[i].x - centre.x, ry = pos[i].y - centre.y;
      err[i] = std::hypot(disp[i].x - (out[0] + out[1] * rx + out[2] * ry), disp[i].y - (out[3] + out[4] * rx + out[5] * ry));
    }
    std::vector<double> sorted = err;
    std::nth_element(sorted.begin(), sorted.begin() + n / 2, sorted.end());
    const double limit = 2.5 * sorted[n / 2] + 1.0;
    size_t kept = 0;
    for (size_t i = 0; i < n; ++i) kept += use[i] = err[i] <= limit;
    if (kept < 6) break;
  }
  return std::isfinite(out[1]) && std::isfinite(out[2]) && std::isfinite(out[4]) && std::isfinite(out[5]);
}

// With `refresh`, the motion is coded from the view's own knots rather than
// from where the receiver has them now.
std::vector<uint8_t> EncoderImpl::MakeMotion(const KnotSet& set, uint32_t span, bool refresh, Motion* chosen) {
  const StreamInfo& st = config_.stream;
  const int32_t lx = (st.width - 1) * kSubpixel, ly = (st.height - 1) * kSubpixel;
  const std::vector<IntPoint>& cur_all = refresh ? receiver_.view().knots : receiver_.knots();
  const size_t border = static_cast<size_t>(receiver_.border_count());
  const size_t n = order_.size();
  const IntPoint centre = receiver_.centre();
  const int step = quant_step_;
  const std::vector<IntPoint> cur(cur_all.begin() + border, cur_all.end());
  // Where each knot should go, in 1/8 pixel relative to where the receiver has it.
  std::vector<IntPoint> want(n);
  for (size_t i = 0; i < n; ++i) {
    const Knot& k = set.knots[order_[i]];
    want[i] = IntPoint{QuantiseCoordinate(k.x, lx) - cur[i].x, QuantiseCoordinate(k.y, ly) - cur[i].y};
  }
  // Try each predictor and keep the shortest packet: every candidate puts
  // each knot within 3/4 step of its target. A refresh predicts from nothing
  // the receiver might have lost: no history.
  reference_ = refresh || !config_.predict_from_history ? MotionReference{} : receiver_.Reference(kMaxSubspace);
  const MotionReference& ref = reference_;
  std::vector<uint8_t> best;
  bool have_best = false;
  std::vector<IntPoint> base(n);
  auto predict = [&](const Motion& m) {
    for (size_t i = 0; i < n; ++i) base[i] = PredictDisplacement(m, ref, i, cur[i], centre, step);
  };
  auto finish = [&](Motion& m) {
    predict(m);
    for (size_t i = 0; i < n; ++i)
      m.steps[i] = IntPoint{QuantiseMotion(want[i].x - base[i].x, step), QuantiseMotion(want[i].y - base[i].y, step)};
    std::vector<uint8_t> coded = CodeMotion(m, refresh);
    if (!have_best || coded.size() < best.size()) best = std::move(coded), *chosen = m;
    have_best = true;
  };
  // The tone every candidate sets: the one fitted last, or for a refresh the
  // whole tone shown (what it corrects may have been lost).
  std::optional<Tone> tone = pending_tone_;
  if (!tone && refresh && !receiver_.tone().identity()) tone = receiver_.tone();
  std::vector<int32_t> xs(n), ys(n);
  for (int global = 0; global < 3; ++global) {  // none, a shared step, a shared affine motion
    Motion m;
    m.sequence = receiver_.frame_number();
    m.span = span;
    m.view_id = receiver_.view_id();
    m.steps.resize(n);
    if (tone) {
      m.tone = true;
      std::copy(tone->gain, tone->gain + 3, m.gain), std::copy(tone->offset, tone->offset + 3, m.offset);
    }
    if (global == 1 && n > 0) {
      for (size_t i = 0; i < n; ++i) xs[i] = QuantiseMotion(want[i].x, step), ys[i] = QuantiseMotion(want[i].y, step);
      std::nth_element(xs.begin(), xs.begin() + n / 2, xs.end());
      std::nth_element(ys.begin(), ys.begin() + n / 2, ys.end());
      m.global = IntPoint{xs[n / 2], ys[n / 2]};
      if (m.global.x == 0 && m.global.y == 0) continue;
    } else if (global == 2) {
      double fit[6];
      if (!FitAffine(cur, want, centre, fit)) continue;
      m.affine = true;
      m.global = IntPoint{static_cast<int32_t>(std::lround(fit[0] / step)), static_cast<int32_t>(std::lround(fit[3] / step))};
      const double scale = double(1 << kAffineBits);
      const double l[4] = {fit[1], fit[2], fit[4], fit[5]};
      for (int k = 0; k < 4; ++k)
        m.linear[k] = static_cast<int32_t>(std::clamp(std::lround(l[k] * scale), long(-kMaxAffine + 1), long(kMaxAffine - 1)));
    }
    finish(m);
    if (!ref.last) continue;
    // From the history: the previous motion (order 1) and its change since
    // the one before (order 2) with least-squares factors, then the
    // subspace's coefficients of what is left (its basis is orthonormal),
    // each prefix of the basis a candidate.
    for (int order = 0; order < 3; ++order) {
      if (order == 2 && !ref.before) break;
      Motion h = m;
      predict(h);
      if (order > 0) {
        // Least squares over both axes of every knot: r ~ a L + b (L - B).
        double a11 = 0, a12 = 0, a22 = 0, b1 = 0, b2 = 0;
        const double sl = double(span) / ref.last_span, sb = ref.before ? double(span) / ref.before_span : 0.0;
        for (size_t i = 0; i < n; ++i) {
          const double l[2] = {(*ref.last)[i].x * sl, (*ref.last)[i].y * sl};
          const double b[2] = {ref.before ? (*ref.before)[i].x * sb : 0.0, ref.before ? (*ref.before)[i].y * sb : 0.0};
          const double r[2] = {double(want[i].x - base[i].x), double(want[i].y - base[i].y)};
          for (int c = 0; c < 2; ++c) {
            const double d = l[c] - b[c];
            a11 += l[c] * l[c], a12 += l[c] * d, a22 += d * d, b1 += l[c] * r[c], b2 += d * r[c];
          }
        }
        double va = 0, vb = 0;
        if (order == 1) {
          if (!(a11 > 0)) continue;
          va = b1 / a11;
        } else {
          const double det = a11 * a22 - a12 * a12;
          if (!(det > 1e-9 * a11 * a22) || !(a22 > 0)) continue;
          va = (b1 * a22 - b2 * a12) / det, vb = (a11 * b2 - a12 * b1) / det;
        }
        auto quarters = [](double v) {
          return static_cast<int32_t>(std::clamp(std::lround(4.0 * v), -long(kMaxVelocity), long(kMaxVelocity)));
        };
        h.velocity = quarters(va);
        h.acceleration = order == 2 ? quarters(vb) : 0;
        if (h.velocity == 0 && h.acceleration == 0) continue;
        if (order == 2 && h.acceleration == 0) continue;  // the same as order 1
        finish(h);  // leaves base at h's prediction
      }
      std::vector<double> coefficients(ref.basis.size());
      for (size_t k = 0; k < ref.basis.size(); ++k) {
        double c = 0;
        for (size_t i = 0; i < n; ++i)
          c += double(ref.basis[k][2 * i]) * (want[i].x - base[i].x) + double(ref.basis[k][2 * i + 1]) * (want[i].y - base[i].y);
        coefficients[k] = c / (1 << kBasisBits) / (kSubspaceUnit * step);
      }
      for (size_t k = 0; k < ref.basis.size(); ++k) {
        h.subspace.push_back(static_cast<int32_t>(
            std::clamp(std::lround(coefficients[k]), -long(kMaxMotionSteps) + 1, long(kMaxMotionSteps) - 1)));
        Motion t = h;
        finish(t);
      }
    }
  }
  return MotionRecord(best, refresh);
}

std::vector<uint8_t> EncoderImpl::MotionRecord(const Motion& m, bool refresh) const {
  return MotionRecord(CodeMotion(m, refresh), refresh);
}

uint32_t EncoderImpl::NewSlot(bool new_knots) const {
  const uint32_t n = receiver_.view_memory();
  for (uint32_t i = 0; i < n; ++i)
    if (!receiver_.stored_view(i)) return i;
  uint32_t best = 0;
  std::pair<bool, uint64_t> best_key{true, UINT64_MAX};
  for (uint32_t i = 0; i < n; ++i) {
    const std::pair<bool, uint64_t> key{!new_knots && receiver_.CanSwitchTo(i), slot_shown_[i]};
    if (key < best_key) best_key = key, best = i;
  }
  return best;
}

namespace {

// A knot source's answer to Relocate that is not a set: no (false) when it
// cannot relocate (kUnsupported), else its error.
Result<bool> RelocateFailed(const Status& status) {
  return status.code() == StatusCode::kUnsupported ? Result<bool>(false) : Result<bool>(status);
}

// A view's tracked knots (not its border knots), in pixels.
std::vector<Knot> TrackedKnots(const View& view) {
  return std::vector<Knot>(view.knots_px.begin() + view.border, view.knots_px.end());
}

// How far apart two configurations of the same tracked knots are in the
// paper's barycentric coordinates: each centred on its centroid and scaled
// to unit RMS radius, the RMS distance between corresponding knots.
std::vector<double> Configuration(const std::vector<Knot>& k, size_t first) {
  const size_t n = k.size() > first ? k.size() - first : 0;
  std::vector<double> out;
  if (n == 0) return out;
  double cx = 0, cy = 0;
  for (size_t i = first; i < k.size(); ++i) cx += k[i].x, cy += k[i].y;
  cx /= n, cy /= n;
  double r = 0;
  for (size_t i = first; i < k.size(); ++i) r += (k[i].x - cx) * (k[i].x - cx) + (k[i].y - cy) * (k[i].y - cy);
  r = std::sqrt(r / n) + 1e-9;
  out.reserve(2 * n);
  for (size_t i = first; i < k.size(); ++i) out.push_back((k[i].x - cx) / r), out.push_back((k[i].y - cy) / r);
  return out;
}

double ConfigurationDistance(const std::vector<double>& a, const std::vector<double>& b) {
  if (a.size() != b.size() || a.empty()) return std::numeric_limits<double>::infinity();
  double d = 0;
  for (size_t i = 0; i < a.size(); ++i) d += (a[i] - b[i]) * (a[i] - b[i]);
  return std::sqrt(d / (a.size() / 2));
}

constexpr size_t kMaxChoiceExamples = 200;

}  // namespace

bool EncoderImpl::CanSwitch() const {
  if (config_.view_candidates <= 0 || !receiver_.has_view()) return false;
  for (uint32_t id = 0; id < receiver_.view_memory(); ++id)
    if (Switchable(id)) return true;
  return false;
}

std::vector<double> EncoderImpl::RbfScores(const std::vector<double>& configuration) const {
  const uint32_t slots = receiver_.view_memory();
  const size_t border = static_cast<size_t>(receiver_.border_count());
  RbfSamples samples;
  samples.dims = static_cast<int>(configuration.size());
  samples.outputs = static_cast<int>(slots);
  auto add = [&](const std::vector<double>& x, uint32_t slot) {
    samples.x.insert(samples.x.end(), x.begin(), x.end());
    for (uint32_t o = 0; o < slots; ++o) samples.y.push_back(o == slot ? 1.0 : 0.0);
  };
  for (uint32_t id = 0; id < slots; ++id)
    if (receiver_.CanSwitchTo(id)) add(Configuration(receiver_.stored_view(id)->knots_px, border), id);
  for (const ChoiceExample& e : choice_examples_)
    if (e.configuration.size() == configuration.size()) add(e.configuration, e.slot);
  RbfSettings settings;
  settings.kernel = RbfKernel::kGaussian;
  settings.polynomial = RbfPolynomial::kNone;
  settings.lambda = 1e-3;  // smoothing: examples at one configuration may disagree
  std::vector<double> scores(slots, 0.0);
  auto model = RbfModel::Fit(samples, settings);
  if (model.ok()) model->Evaluate(configuration.data(), scores.data());
  return scores;
}

EncoderImpl::ViewChoice EncoderImpl::ChooseView(const std::vector<Knot>& knots, const FrameView& target) {
  ViewChoice choice;
  const View& shown = receiver_.view();
  const size_t border = static_cast<size_t>(receiver_.border_count());
  const std::vector<double> here = Configuration(knots, border);
  const bool rbf = config_.view_ranking == ViewRanking::kRbf;
  const std::vector<double> scores = rbf ? RbfScores(here) : std::vector<double>();
  std::vector<std::pair<double, uint32_t>> ranked;  // lower first
  for (uint32_t id = 0; id < receiver_.view_memory(); ++id)
    if (Switchable(id))
      ranked.emplace_back(rbf ? -scores[id] : ConfigurationDistance(Configuration(receiver_.stored_view(id)->knots_px, border), here), id);
  if (ranked.empty() || config_.view_candidates <= 0) return choice;
  const size_t keep = std::min(ranked.size(), size_t(config_.view_candidates));
  std::partial_sort(ranked.begin(), ranked.begin() + keep, ranked.end());
  // Analysis by synthesis decides: each candidate warped to the knots.
  choice.shown_error = WarpErrorAt(shown, knots, target);
  for (size_t c = 0; c < keep; ++c) {
    const double e = WarpErrorAt(*receiver_.stored_view(ranked[c].second), knots, target);
    if (choice.id < 0 || e < choice.error) choice.error = e, choice.id = static_cast<int>(ranked[c].second);
  }
  if (rbf) {  // what the error chose here, for the map to learn
    const uint32_t best = choice.error < choice.shown_error ? static_cast<uint32_t>(choice.id) : receiver_.view_id();
    if (choice_examples_.size() >= kMaxChoiceExamples) choice_examples_.erase(choice_examples_.begin());
    choice_examples_.push_back(ChoiceExample{here, best});
  }
  return choice;
}

std::vector<uint8_t> EncoderImpl::MotionRecord(const std::vector<uint8_t>& coded, bool refresh) {
  wire::Packet packet;
  if (refresh) {
    packet.set_knot_refresh(coded.data(), coded.size());
  } else {
    packet.set_params(coded.data(), coded.size());
  }
  std::string bytes = packet.SerializeAsString();
  return std::vector<uint8_t>(bytes.begin(), bytes.end());
}

// Rough bits of one knot's step under the motion coder (knot_coding.cc):
// the moved flag, then per axis a zero flag, a sign and an Exp-Golomb magnitude.
double StepBits(IntPoint s) {
  if (s.x == 0 && s.y == 0) return 0.4;
  auto axis = [](int32_t v) {
    if (v == 0) return 0.6;
    int lg = 0;
    for (uint32_t m = uint32_t(std::abs(v)); m > 1; m >>= 1) ++lg;
    return 1.0 + 2.0 * lg + 1.0;
  };
  return 1.5 + axis(s.x) + axis(s.y);
}

// Analysis by synthesis, knot by knot: each knot's step is chosen among its
// target, holding it where the receiver has it, the prediction alone (step
// 0), half-way, and one step shorter on either axis or both, by the error of
// its own triangles against the frame plus lambda times its bits. A knot that
// slid off a moving hand onto the wall is held; one on a flat cheek follows
// the prediction for free; where the tracker is off, a cheaper place is often
// also a better one. With lambda 0 only holding is considered, when it is
// clearly better. Returns whether any step changed.
// Then, with knot_search_passes > 1, a local search over the knots jointly:
// a knot whose triangles changed since it was last visited (it or a
// neighbour moved) is visited again and tries one step further or back on
// each axis from where it is, until nothing changes or the passes are spent.
// A knot's best place depends on where its neighbours went: the first pass
// alone leaves each knot fitted to neighbours that then moved.
// A refresh codes the knots from the view's own; holding a knot still means
// coding where the receiver has it now.
bool EncoderImpl::ChooseSteps(const FrameView& target, bool refresh, Motion* m) {
  const View& view = receiver_.view();
  // The receiver shows the warped view in the tone this packet leaves it
  // with: the search measures that picture, not the view's own colours,
  // or it bends the knots to fake a change of brightness the tone corrects.
  const Tone tone = ToneAfter(*m, receiver_.tone());
  const Image* source = &view.image;
  if (!tone.identity()) {
    toned_view_ = view.image;
    ApplyToneTo(tone, &toned_view_);
    source = &toned_view_;
  }
  const std::vector<IntPoint>& cur = receiver_.knots();
  const std::vector<IntPoint>& from = refresh ? view.knots : cur;
  const size_t border = static_cast<size_t>(receiver_.border_count());
  const size_t n = m->steps.size();
  if (n == 0 || cur.size() != border + n) return false;
  if (incident_.empty()) {  // a new view: which triangles touch each knot
    incident_.assign(cur.size(), {});
    for (size_t id = 0; id < view.mesh.size(); ++id) {
      const Triangle& t = view.mesh[id];
      for (uint16_t v : {t.a, t.b, t.c}) incident_[v].push_back(uint32_t(id));
    }
  }
  search_errors_.Reset(view.mesh.size());  // measurements hold for this target only
  const IntPoint centre = receiver_.centre();
  const int step = quant_step_;
  std::vector<Knot> moved(cur.size());
  std::vector<IntPoint> base(n);
  auto place = [&](size_t i, IntPoint s) {
    const IntPoint& f = from[border + i];
    return Knot{(f.x + base[i].x + s.x * step) / float(kSubpixel), (f.y + base[i].y + s.y * step) / float(kSubpixel)};
  };
  for (size_t i = 0; i < cur.size(); ++i) moved[i] = Knot{cur[i].x / float(kSubpixel), cur[i].y / float(kSubpixel)};
  for (size_t i = 0; i < n; ++i) {
    base[i] = PredictDisplacement(*m, reference_, i, from[border + i], centre, step);
    moved[border + i] = place(i, m->steps[i]);
  }
  const int grid = std::max(1, std::min(target.width, target.height) / kGateSamplesAcross);
  // The weight of a bit in the units of this picture's sampled sums.
  const double lambda = knot_lambda_ / RdErrorScale(target.width, target.height, grid);
  // A face knot's error counts face_weight times: its bits weigh that much less.
  const std::vector<uint8_t>& face = view_face_[receiver_.view_id()];
  const bool weigh_face = lambda > 0 && config_.face_weight != 1.0 && face.size() == n;
  const int passes = lambda > 0 ? config_.knot_search_passes : 1;  // 1.. by Create's check
  // The knots to visit: all at first, then those whose triangles changed.
  std::vector<char> dirty(n, 1);
  auto moved_knot = [&](size_t k) {
    for (const uint32_t id : incident_[k]) {
      const Triangle& t = view.mesh[id];
      for (uint16_t v : {t.a, t.b, t.c})
        if (v >= border) dirty[v - border] = 1;
    }
  };
  // Knot k's triangles' error with the knots at `moved`. A knot visited
  // again finds most of its triangles as they were measured. A receiver
  // that draws the mesh draws the triangles the knots turned over under the
  // rest, where they do not show: they count nothing. (A thin-plate spline
  // has no triangles to hide: its picture folds where the mesh does.)
  const TurnedTriangles turned =
      config_.stream.warp == WarpKind::kMesh ? TurnedTriangles::kHidden : TurnedTriangles::kCounted;
  auto measure = [&](size_t k, uint64_t limit) {
    return search_errors_.Measure(*source, view.knots_px, moved, view.mesh, incident_[k], target, grid, limit, turned);
  };
  bool changed = false;
  for (int pass = 0; pass < passes; ++pass) {
    bool any = false;
    for (size_t i = 0; i < n; ++i) {
      if (!dirty[i]) continue;
      dirty[i] = 0;
      const size_t k = border + i;
      const IntPoint go = m->steps[i];
      IntPoint distinct[9];
      int distinct_count = 0;
      auto add = [&](IntPoint s) {
        if (std::find(distinct, distinct + distinct_count, s) == distinct + distinct_count) distinct[distinct_count++] = s;
      };
      if (pass == 0) {
        const IntPoint& c = cur[k];
        const IntPoint& f = from[k];
        const IntPoint hold{QuantiseMotion(c.x - f.x - base[i].x, step), QuantiseMotion(c.y - f.y - base[i].y, step)};
        auto toward = [](int32_t v) { return v > 0 ? v - 1 : v < 0 ? v + 1 : 0; };
        const IntPoint all[] = {go,
                                hold,
                                IntPoint{0, 0},
                                IntPoint{go.x / 2, go.y / 2},
                                IntPoint{toward(go.x), toward(go.y)},
                                IntPoint{toward(go.x), go.y},
                                IntPoint{go.x, toward(go.y)},
                                IntPoint{0, go.y},
                                IntPoint{go.x, 0}};
        const int count = lambda > 0 ? int(std::size(all)) : 2;
        for (int j = 0; j < count; ++j) add(all[j]);
      } else {
        for (IntPoint s : {go, IntPoint{go.x + 1, go.y}, IntPoint{go.x - 1, go.y}, IntPoint{go.x, go.y + 1},
                           IntPoint{go.x, go.y - 1}})
          add(s);
      }
      if (distinct_count == 1) continue;  // nothing to choose (a still knot): go it is
      IntPoint choice = go;
      if (lambda > 0) {
        // Rate-distortion: the error summed over the knot's triangles plus
        // lambda per (estimated) bit. A candidate's measurement stops once
        // its error alone costs more than the best so far: it cannot win.
        const double knot_lambda = weigh_face && face[i] ? lambda / config_.face_weight : lambda;
        double best = 0;
        bool judged = false;
        for (int j = 0; j < distinct_count; ++j) {
          const double bits = knot_lambda * StepBits(distinct[j]);
          if (judged && bits >= best) continue;
          const uint64_t limit = judged ? static_cast<uint64_t>(best - bits) : UINT64_MAX;
          moved[k] = place(i, distinct[j]);
          const WarpError e = measure(k, limit);
          if (e.samples == 0) continue;  // off the picture or all turned over: nothing to judge by
          if (judged && e.sum > limit) continue;
          const double cost = double(e.sum) + bits;
          if (!judged || cost < best) best = cost, choice = distinct[j];
          judged = true;
        }
      } else {
        double error[2] = {0, 0};
        int tried = 0;
        for (int j = 0; j < 2; ++j) {
          moved[k] = place(i, distinct[j]);
          const WarpError e = measure(k, UINT64_MAX);
          if (e.samples == 0) break;
          error[tried++] = e.mean();
        }
        if (tried == 2 && error[1] < kGateMargin * error[0]) choice = distinct[1];  // holding is clearly better
      }
      moved[k] = place(i, choice);
      if (!(choice == go)) {
        m->steps[i] = choice, changed = any = true;
        moved_knot(k);
      }
    }
    if (!any) break;
  }
  return changed;
}

Status EncoderImpl::Emit(const std::vector<uint8_t>& packet, KeyframeReason reason, const FrameView& frame,
                          std::vector<EncodedFrame>* out, bool view_update) {
  const std::optional<uint32_t> shown = receiver_.has_view() ? std::optional<uint32_t>(receiver_.view_id()) : std::nullopt;
  KNOTCAST_RETURN_IF_ERROR(receiver_.Apply(packet.data(), packet.size()));
  // A keyframe's view has its own knots; an update's, the view it replaces'.
  if (reason != KeyframeReason::kNone) view_face_[receiver_.view_id()] = keyframe_face_;
  if (view_update) view_face_[receiver_.view_id()] = shown ? view_face_[*shown] : std::vector<uint8_t>();
  const double bits = 8.0 * framing_.Add(packet);
  bits_spent_ += bits;
  if (reason == KeyframeReason::kNone && !view_update) {
    motion_bits_ += bits, ++motion_frames_;
    if (config_.knot_bits_per_frame > 0) {
      knot_bits_total_ += bits, ++knot_frames_total_;
      recent_knot_bits_.push_back(bits);
      while (recent_knot_bits_.size() > std::max<size_t>(1, size_t(std::lround(kKnotCostWindowS * fps_))))
        recent_knot_bits_.pop_front();
    }
  }
  EncodedFrame e;
  e.packet = packet;
  e.keyframe = reason;
  e.view_update = view_update;
  if (reason != KeyframeReason::kNone || view_update) e.picture_scale = static_cast<uint32_t>(picture_scale_);
  const int step = AnalysisStep(frame.width, frame.height);
  e.error = MeanAbsError(receiver_.SampledPicture(step), frame, step);
  e.knots = receiver_.knots().size();
  e.view_id = receiver_.view_id();
  slot_shown_[e.view_id] = ++records_;
  if (reason != KeyframeReason::kNone || view_update) keyframe_error_ = e.error;
  last_error_ = e.error;
  out->push_back(std::move(e));
  return Status::Ok();
}

// The held-back frames go out as one span: the first record carries the
// knots of the last frame, the others are empty and in-betweened. A span that
// moves nothing is all empty records.
Status EncoderImpl::EmitSpan(std::vector<EncodedFrame>* out, double refresh_growth) {
  last_span_switched_ = false;
  if (held_.empty()) return Status::Ok();
  const uint32_t span = static_cast<uint32_t>(held_.size());
  const bool refresh = refresh_requested_ || (config_.knot_refresh_s > 0 &&
                                              (frame_index_ + 1 - last_knot_refresh_) / fps_ >= config_.knot_refresh_s);
  shown_view_ = receiver_.view_id();
  Motion motion;
  std::vector<uint8_t> packet = MakeMotion(held_.back().knots, span, refresh, &motion);
  if (ChooseSteps(held_.back().image.view(), refresh, &motion)) packet = MotionRecord(motion, refresh);
  // A stored view of the same knots may show the span's last frame better at
  // the knots the packet sends: the same packet then names it, and the
  // receiver switches (undone here when the packet is refused). Not with a
  // refresh, which codes the knots from the view's own.
  std::optional<ReceiverState> before_switch;
  if (!refresh && CanSwitch()) {
    ReceiverState trial = receiver_;
    if (trial.Apply(packet.data(), packet.size()).ok()) {
      const ViewChoice c = ChooseView(trial.SpanEndPx(), held_.back().image.view());
      double limit = (1.0 - config_.switch_gain) * c.shown_error;
      if (refresh_growth > 0) limit = std::min(limit, c.shown_error - 0.5 * refresh_growth);
      if (c.id >= 0 && c.error < limit) {
        before_switch = receiver_;
        receiver_.SwitchTo(static_cast<uint32_t>(c.id));
        incident_.clear();  // another mesh
        // The knots' steps again, for the view the packet will show.
        packet = MakeMotion(held_.back().knots, span, false, &motion);
        if (ChooseSteps(held_.back().image.view(), false, &motion)) packet = MotionRecord(motion, false);
      }
    }
  }
  const bool switched = before_switch.has_value();
  last_span_switched_ = switched;
  // A refresh is sent even when it moves nothing: it is what puts a receiver right.
  auto moves = [](const Motion& m) {
    return m.tone || m.affine || m.global.x != 0 || m.global.y != 0 || m.velocity != 0 || m.acceleration != 0 ||
           std::any_of(m.subspace.begin(), m.subspace.end(), [](int32_t c) { return c != 0; }) ||
           std::any_of(m.steps.begin(), m.steps.end(), [](const IntPoint& p) { return p.x != 0 || p.y != 0; });
  };
  const bool still = !refresh && !switched && !moves(motion);
  if (refresh) refresh_requested_ = false, last_knot_refresh_ = frame_index_ + 1 - span;
  for (uint32_t j = 0; j < span; ++j) {
    std::vector<uint8_t> record = (j == 0 && !still) ? packet : std::vector<uint8_t>();
    Status st = Emit(record, KeyframeReason::kNone, held_[j].image.view(), out);
    if (!st.ok() && j == 0 && !record.empty()) {
      // Knots the receiver would refuse (a mesh folded far beyond a real
      // motion, or a zoom that leaves the view too far behind): hold the
      // picture instead and start a new view next frame.
      force_keyframe_ = true;
      if (before_switch) receiver_ = std::move(*before_switch), incident_.clear();
      st = Emit({}, KeyframeReason::kNone, held_[j].image.view(), out);
    } else if (st.ok() && j == 0 && switched) {
      out->back().view_switch = true;
    }
    if (!st.ok()) return Status(StatusCode::kInternal, "encoder cannot decode its own record: " + st.message());
  }
  if (!still) pending_tone_.reset();
  AdaptKnotLambda();
  if (config_.tone_compensation) {
    // The next packet's tone: the picture now shown against the frame it stands for.
    const FrameView last = held_.back().image.view();
    const int step = AnalysisStep(last.width, last.height);
    // Six numbers need fewer samples than the analysis grid has: every other one.
    const ToneFit fit = FitTone(receiver_.SampledPicture(step), last, 2 * step, receiver_.tone());
    if (fit.tone != receiver_.tone() && fit.before - fit.after > kToneWorthGrey) pending_tone_ = fit.tone;
  }
  for (Held& h : held_) spare_images_.push_back(std::move(h.image));
  held_.clear();
  return Status::Ok();
}

Result<std::vector<EncodedFrame>> EncoderImpl::Encode(const FrameView& frame) {
  const StreamInfo& st = config_.stream;
  if (!frame.data || frame.width != st.width || frame.height != st.height || frame.stride < 3 * frame.width)
    return InvalidArgument("frame does not match the stream's size");
  std::vector<EncodedFrame> out;
  cv::Mat small = SmallGrey(frame);
  if (cut_pending_) {
    cut_pending_ = false;
    if (SceneChange(small, pending_before_small_) < config_.scene_cut_threshold / 2) {
      // One frame unlike the frames either side of it (a glitch, a flash):
      // the receiver holds the picture through it, and the frame after
      // follows on from the one before; the tracker never saw it.
      const double error = last_error_;  // the frame's own error is no growth of the warp's
      KNOTCAST_RETURN_IF_ERROR(Emit({}, KeyframeReason::kNone, pending_frame_.view(), &out));
      last_error_ = error;
      ++frame_index_;
      prev_small_ = pending_before_small_;
    } else {
      auto cut = EncodeFrame(pending_frame_.view(), true);  // prev_small_ is still the cut frame's
      if (!cut.ok()) return cut.status();
      out = std::move(cut.value());
    }
  }
  const bool cut = SceneCut(std::move(small));
  if (cut && packet_interval_ >= 2 && receiver_.has_view()) {
    // Its record waits a frame (less than a span's frames wait): the
    // frame after tells a cut from a one-frame transient.
    KNOTCAST_RETURN_IF_ERROR(EmitSpan(&out));  // the frames before end their span early
    if (pending_frame_.width != frame.width || pending_frame_.height != frame.height)
      pending_frame_ = Image(frame.width, frame.height);
    CopyFrame(frame, &pending_frame_);
    pending_before_small_ = prev_small_before_;  // SceneCut makes a new picture each frame: shared, never written
    cut_pending_ = true;
    return out;
  }
  auto rest = EncodeFrame(frame, cut);
  if (!rest.ok()) return rest.status();
  out.insert(out.end(), std::make_move_iterator(rest->begin()), std::make_move_iterator(rest->end()));
  return out;
}

Result<std::vector<EncodedFrame>> EncoderImpl::EncodeFrame(const FrameView& frame, bool cut) {
  const bool first = frame_index_ == 0;

  Result<KnotSet> set = first ? source_->Reseed(frame) : source_->Track(frame);
  if (!set.ok()) return set.status();
  if (set->knots.size() > size_t(kMaxKnots)) return InvalidArgument("knot source returned too many knots");

  KeyframeReason reason = KeyframeReason::kNone;
  bool relocated = false;  // the source's knots were moved by a reuse that did not happen
  const size_t repaired = std::count(set->repaired.begin(), set->repaired.end(), uint8_t{1});
  const double since_key = (frame_index_ - last_keyframe_) / fps_;
  const bool new_set = set->generation != generation_ || set->knots.size() != order_.size();  // the tracker reseeded
  bool lost = false;  // tracking lost, and the view not kept through it
  if (!first && !cut && held_reason_ == KeyframeReason::kNone &&
      (new_set || 2 * repaired > set->knots.size() || force_keyframe_)) {
    auto kept = KeepViewThroughLoss(frame, new_set, &set.value(), &relocated);
    if (!kept.ok()) return kept.status();
    lost = !kept.value();
  }
  if (first) {
    reason = KeyframeReason::kFirst;
  } else if (cut) {
    reason = KeyframeReason::kSceneCut;
  } else if (lost) {
    reason = KeyframeReason::kTrackingLost;
  } else if (held_reason_ != KeyframeReason::kNone) {
    reason = held_reason_;  // the new view held back: its knots are not the view's
  } else if (keyframe_requested_ ||
             (refresh_requested_ && updates_since_key_ > 0 && (!acked_views_ || !ReceiverHolds(receiver_.view_id())))) {
    // (A knot refresh cannot restore a lost update; a receiver that reports
    // holding the view shown lost none.)
    reason = KeyframeReason::kRequested;
  } else if (since_key >= RefreshSpacing() &&
             last_error_ > keyframe_error_ && !receiver_.dissolving()) {
    // (The error of a switch's cross-dissolve passes by itself.)
    // Refresh only when the budget can pay for a picture like the last one;
    // the more it holds beyond that, the smaller the growth of the error that
    // is worth a refresh (unspent bits buy nothing).
    // In the last interval of a stream of known length, what is left of the
    // whole budget is what a refresh may spend.
    // An update costs what the warp got wrong, less than a keyframe.
    const bool update = UpdatesOn();
    const double picture_bits = 8.0 * (update && last_update_bytes_ > 0 ? last_update_bytes_
                                                                         : last_keyframe_bytes_ / (update ? 2 : 1));
    const double now = (frame_index_ + 1) / fps_, left = SecondsLeft(now);
    const bool last_interval = left <= RefreshSpacing();
    const double avail = last_interval ? BudgetTo(now + left) - bits_spent_ - motion_share_ * Budget(left)
                                       : BudgetTo(now + 0.5) - bits_spent_;
    // A smaller picture than the last is worth it at the end (else the bits go unspent).
    const double affordable = (last_interval ? 0.35 : 0.7) * picture_bits;
    double wanted = config_.refresh_error * std::clamp(picture_bits / std::max(avail, 1.0), 0.25, 1.0);
    // A stream that has spent well under its budget so far refreshes at a
    // smaller growth still (nothing else would spend the bits): none at
    // 10 % unspent.
    wanted *= std::clamp(1.0 - 20.0 * (Unspent(now) - 0.05), 0.0, 1.0);
    // A view kept through lost tracking instead of a keyframe is refreshed
    // once the error has grown as much as a refresh is ever wanted for, in
    // debt or not: an update, at most, where the keyframe would have been.
    if (config_.target_kbps <= 0 ? last_error_ - keyframe_error_ > config_.refresh_error
                                 : (avail >= affordable && last_error_ - keyframe_error_ > wanted) ||
                                       (keyframe_skipped_ && last_error_ - keyframe_error_ > config_.refresh_error))
      reason = KeyframeReason::kRefresh;
  }

  std::vector<EncodedFrame> out;
  if (reason == KeyframeReason::kRefresh && UpdatesOn() && !switch_tried_ && CanSwitch()) {
    // A stored view may be what the frame needs: this frame ends the span,
    // which switches when that undoes half the error's growth; if it does
    // not, the next frame is the update.
    HoldFrame(frame, std::move(set.value()));
    KNOTCAST_RETURN_IF_ERROR(EmitSpan(&out, std::max(last_error_ - keyframe_error_, 1e-6)));
    switch_tried_ = !last_span_switched_;
    ++frame_index_;
    return out;
  }
  if (reason == KeyframeReason::kRefresh && UpdatesOn()) {
    KNOTCAST_RETURN_IF_ERROR(EmitSpan(&out));  // the frames before the update end their span early
    pending_tone_.reset();  // the update gives the picture the frame's own colours
    auto update = MakeViewUpdate(frame, set.value());
    if (!update.ok()) return update.status();
    if (!update->empty()) {
      switch_tried_ = false;
      last_keyframe_ = frame_index_;
      keyframe_skipped_ = false;  // the update is the picture it stood for
      last_update_bytes_ = update->size();
      ++views_;
      ++updates_since_key_;
      incident_.clear();  // the mesh is triangulated again
      Status st = Emit(update.value(), KeyframeReason::kNone, frame, &out, true);
      if (!st.ok()) return Status(StatusCode::kInternal, "encoder cannot decode its own view update: " + st.message());
      ++frame_index_;
      return out;
    }
    reason = KeyframeReason::kTrackingLost;  // this frame's knots would be refused: a new view
  }
  if (reason != KeyframeReason::kNone) {
    KNOTCAST_RETURN_IF_ERROR(EmitSpan(&out));  // the frames before the new view end their span early
    if (reason == KeyframeReason::kSceneCut) {
      auto back = ReturnBeforeCut(frame, &out, &relocated);
      if (!back.ok()) return back.status();
      if (back.value()) {
        before_cut_ = BeforeCut{};
        held_reason_ = KeyframeReason::kNone;
        ++frame_index_;
        return out;
      }
      // (While a cut is held the frame before is the new scene's.)
      if (held_reason_ == KeyframeReason::kNone) RememberBeforeCut();
    }
    if (reason == KeyframeReason::kSceneCut || reason == KeyframeReason::kTrackingLost) {
      auto reused = ReuseView(frame, &out, &relocated);
      if (!reused.ok()) return reused.status();
      if (reused.value()) {
        held_reason_ = KeyframeReason::kNone;
        ++frame_index_;
        return out;
      }
      if (HoldNewPicture()) {
        // The receiver holds the picture; a held cut stays a cut.
        if (held_reason_ == KeyframeReason::kNone) held_reason_ = reason;
        KNOTCAST_RETURN_IF_ERROR(Emit({}, KeyframeReason::kNone, frame, &out));
        ++frame_index_;
        return out;
      }
    }
    held_reason_ = KeyframeReason::kNone;
    if (!first && (!new_set || relocated)) {  // a new view starts from fresh knots
      set = source_->Reseed(frame);
      if (!set.ok()) return set.status();
      if (set->knots.size() > size_t(kMaxKnots)) return InvalidArgument("knot source returned too many knots");
    }
    auto packet = MakeKeyframe(frame, set.value(), first);
    if (!packet.ok()) return packet.status();
    generation_ = set->generation;
    choice_examples_.clear();  // other knots
    force_keyframe_ = false;
    keyframe_requested_ = false;
    switch_tried_ = false;
    incident_.clear();
    last_keyframe_ = last_picture_ = frame_index_;
    keyframe_skipped_ = false;
    last_knot_refresh_ = frame_index_;
    refresh_requested_ = false;
    last_keyframe_bytes_ = packet->size();
    updates_since_key_ = 0;
    pending_tone_.reset();
    ++views_;
    Status st = Emit(packet.value(), reason, frame, &out);
    if (!st.ok()) return Status(StatusCode::kInternal, "encoder cannot decode its own keyframe: " + st.message());
  } else {
    if (refresh_requested_ && !held_.empty()) {
      // A receiver is off: the frames held end their span as they would
      // have, and this frame is a refresh of its own, exact at once.
      refresh_requested_ = false;
      const Status st = EmitSpan(&out);
      refresh_requested_ = true;
      KNOTCAST_RETURN_IF_ERROR(st);
    }
    HoldFrame(frame, std::move(set.value()));
    if (held_.size() >= size_t(packet_interval_) || refresh_requested_) KNOTCAST_RETURN_IF_ERROR(EmitSpan(&out));
  }
  ++frame_index_;
  return out;
}

Result<bool> EncoderImpl::KeepViewThroughLoss(const FrameView& frame, bool new_set, KnotSet* set, bool* relocated) {
  if (!receiver_.has_view() || (frame_index_ - last_picture_) / fps_ >= keyframe_budget_s_) return false;
  // The tracker's repairs stand in for the knots it lost, unless the
  // receiver refused them (a folded mesh): then, as for a new set, the
  // view's own knots are found again.
  if (!new_set && !force_keyframe_) return keyframe_skipped_ = true;
  const View& view = receiver_.view();
  const std::vector<Knot> view_knots = TrackedKnots(view);
  auto found = source_->Relocate(view.image.view(), view_knots, frame);
  if (!found.ok()) return RelocateFailed(found.status());
  *relocated = true;
  if (found->knots.size() != view_knots.size()) return false;
  force_keyframe_ = false;
  *set = std::move(found.value());
  generation_ = set->generation;
  order_.resize(view_knots.size());  // the view's own order
  std::iota(order_.begin(), order_.end(), size_t{0});
  incident_.clear();
  return keyframe_skipped_ = true;
}

Result<bool> EncoderImpl::ReuseView(const FrameView& frame, std::vector<EncodedFrame>* out, bool* relocated) {
  if (config_.view_candidates <= 0 || receiver_.view_memory() < 2 || !receiver_.has_view()) return false;
  // The stored view most like the frame, by the scene-cut measure (SceneCut
  // has just made the frame's picture for it).
  const cv::Mat& here = prev_small_;
  int best = -1;
  double best_diff = config_.scene_cut_threshold / 2;  // a view of the same scene, clearly
  for (uint32_t id = 0; id < receiver_.view_memory(); ++id) {
    const View* v = receiver_.stored_view(id);
    if (!v || !ReceiverHolds(id)) continue;
    const double diff = SceneChange(here, SmallGrey(v->image.view()));
    if (diff < best_diff) best_diff = diff, best = static_cast<int>(id);
  }
  if (best < 0) return false;
  const uint32_t slot = static_cast<uint32_t>(best);
  const View& view = *receiver_.stored_view(slot);
  auto set = source_->Relocate(view.image.view(), TrackedKnots(view), frame);
  if (!set.ok()) return RelocateFailed(set.status());
  *relocated = true;
  // Good enough when it warps about as well as a new keyframe would look.
  return ShowStoredView(slot, set.value(), frame, keyframe_error_ + 0.5 * config_.refresh_error, 4, out);
}

// Cuts faster than the budget repays them (a fast pan is a cut on every
// frame) would make a keyframe a frame: once the stream is this many
// seconds of budget in debt, a new picture comes no sooner than
// kHeldPictureSpacingS after the last. No dev clip's keyframe comes more
// than 1.9 s in debt, so ordinary streams never hold.
constexpr double kHoldFromDebtS = 2.5;
constexpr double kHeldPictureSpacingS = 1.0;

bool EncoderImpl::HoldNewPicture() const {
  if (config_.target_kbps <= 0 || !receiver_.has_view()) return false;
  return DebtSeconds((frame_index_ + 1) / fps_) > kHoldFromDebtS &&
         (frame_index_ - last_picture_) / fps_ < kHeldPictureSpacingS;
}

void EncoderImpl::RememberBeforeCut() {
  before_cut_ = BeforeCut{};
  if (!receiver_.has_view() || prev_small_before_.empty()) return;
  const uint32_t slot = receiver_.view_id();
  if (slot >= receiver_.stored_at().size() || receiver_.stored_at()[slot] == 0) return;
  before_cut_.slot = static_cast<int>(slot);
  before_cut_.stored_at = receiver_.stored_at()[slot];
  before_cut_.frame = frame_index_;
  before_cut_.error = last_error_;
  before_cut_.small = prev_small_before_;
  before_cut_.picture = receiver_.picture();
  const std::vector<Knot>& shown = receiver_.knots_px();
  before_cut_.knots.assign(shown.begin() + receiver_.border_count(), shown.end());
}

Result<bool> EncoderImpl::ReturnBeforeCut(const FrameView& frame, std::vector<EncodedFrame>* out, bool* relocated) {
  const BeforeCut& b = before_cut_;
  if (b.slot < 0 || config_.view_candidates <= 0 || (frame_index_ - b.frame) / fps_ > keyframe_budget_s_) return false;
  const uint32_t slot = static_cast<uint32_t>(b.slot);
  const View* view = receiver_.stored_view(slot);
  // The same view still in its slot, held by the receiver, and the frame the scene it left.
  if (!view || receiver_.stored_at()[slot] != b.stored_at || !ReceiverHolds(slot) ||
      view->knots.size() != b.knots.size() + size_t(view->border) ||
      !(SceneChange(prev_small_, b.small) < config_.scene_cut_threshold / 2))
    return false;
  auto set = source_->Relocate(b.picture.view(), b.knots, frame);
  if (!set.ok()) return RelocateFailed(set.status());
  *relocated = true;
  // Good enough when it warps about as well as it did before the cut. (The
  // picture shown then is blurrier than the frame: fewer knots pass the
  // check both ways than from a view's own picture; the tracker counts
  // tracking lost from half.)
  return ShowStoredView(slot, set.value(), frame, std::max(keyframe_error_, b.error) + 0.5 * config_.refresh_error,
                        2, out);
}

Result<bool> EncoderImpl::ShowStoredView(uint32_t slot, const KnotSet& set, const FrameView& frame, double limit,
                                         int lost_share, std::vector<EncodedFrame>* out) {
  const View& view = *receiver_.stored_view(slot);
  const size_t tracked = view.knots_px.size() - size_t(view.border);
  if (set.knots.size() != tracked) return false;
  const size_t lost = std::count(set.repaired.begin(), set.repaired.end(), uint8_t{1});
  if (size_t(lost_share) * lost > tracked) return false;
  const StreamInfo& st = config_.stream;
  const int32_t lx = (st.width - 1) * kSubpixel, ly = (st.height - 1) * kSubpixel;
  std::vector<Knot> knots(view.knots_px.begin(), view.knots_px.begin() + view.border);
  for (const Knot& k : set.knots)
    knots.push_back(Knot{QuantiseCoordinate(k.x, lx) / float(kSubpixel), QuantiseCoordinate(k.y, ly) / float(kSubpixel)});
  if (!(WarpErrorAt(view, knots, frame) <= limit)) return false;

  // The receiver shows the view first (as a decoder does on reading the
  // refresh), then the refresh moves its own knots to the frame's.
  ReceiverState before = receiver_;
  shown_view_ = receiver_.view_id();
  if (slot != receiver_.view_id()) {
    if (receiver_.CanSwitchTo(slot)) {
      receiver_.SwitchTo(slot);
    } else {
      receiver_.ShowAcross(slot);
    }
  }
  order_.resize(tracked);
  std::iota(order_.begin(), order_.end(), size_t{0});
  incident_.clear();
  pending_tone_.reset();
  Motion motion;
  std::vector<uint8_t> packet = MakeMotion(set, 1, true, &motion);
  if (ChooseSteps(frame, true, &motion)) packet = MotionRecord(motion, true);
  if (!Emit(packet, KeyframeReason::kNone, frame, out).ok()) {
    receiver_ = std::move(before);  // refused: a keyframe instead
    incident_.clear();
    return false;
  }
  out->back().view_switch = true;
  generation_ = set.generation;
  choice_examples_.clear();
  keyframe_error_ = out->back().error;
  last_keyframe_ = last_knot_refresh_ = frame_index_;
  keyframe_skipped_ = false;
  refresh_requested_ = force_keyframe_ = switch_tried_ = false;
  updates_since_key_ = 0;
  return true;
}

void EncoderImpl::HoldFrame(const FrameView& frame, KnotSet knots) {
  Held h;
  if (!spare_images_.empty()) {
    h.image = std::move(spare_images_.back());
    spare_images_.pop_back();
  } else {
    h.image = Image(frame.width, frame.height);
  }
  CopyFrame(frame, &h.image);
  h.knots = std::move(knots);
  held_.push_back(std::move(h));
}

Result<std::vector<EncodedFrame>> EncoderImpl::Flush() {
  std::vector<EncodedFrame> out;
  if (cut_pending_) {  // the last frame cut: no frame after it to tell otherwise
    cut_pending_ = false;
    auto cut = EncodeFrame(pending_frame_.view(), true);
    if (!cut.ok()) return cut.status();
    out = std::move(cut.value());
  }
  KNOTCAST_RETURN_IF_ERROR(EmitSpan(&out));
  return out;
}

}  // namespace

// 1/320 of the picture's larger side: finer costs knot bits that buy more
// picture as keyframe bytes (measured at 8 kbit/s).
int DefaultKnotStep(int width, int height) {
  return std::clamp(static_cast<int>(std::lround(6.0 * std::max(width, height) / 240.0)), 1, int(kMaxQuantStep));
}

int PacketInterval(const EncoderConfig& config) {
  return config.packet_interval > 0 ? config.packet_interval : AutoPacketInterval(config);
}

InbetweenKind DefaultInbetween(int packet_interval) {
  return packet_interval >= 4 ? InbetweenKind::kRbfTime : InbetweenKind::kLinear;
}

Result<std::unique_ptr<Encoder>> Encoder::Create(const EncoderConfig& config, KnotSource* source) {
  KNOTCAST_RETURN_IF_ERROR(ValidateStreamInfo(config.stream));
  if (config.stream.version != kBitstreamVersion) return InvalidArgument("an encoder writes only the current bitstream version");
  if (!source) return InvalidArgument("encoder needs a knot source");
  if (config.border_per_edge < 2 || config.border_per_edge > kMaxBorderPerEdge)
    return InvalidArgument("border_per_edge must be 2..64");
  if (config.quant_step < 0 || config.quant_step > int(kMaxQuantStep)) return InvalidArgument("quant_step must be 0..64");
  if (config.keyframe_quality < 1 || config.keyframe_quality > 100) return InvalidArgument("keyframe_quality must be 1..100");
  if (config.keyframe_codec != KeyframeCodec::kWebP && config.keyframe_codec != KeyframeCodec::kAv1)
    return InvalidArgument("keyframe_codec must be kWebP or kAv1");
  if (!(config.min_update_interval_s >= 0 && config.min_update_interval_s <= 3600))
    return InvalidArgument("min_update_interval_s must be 0..3600");
  if (config.view_ranking != ViewRanking::kNearest && config.view_ranking != ViewRanking::kRbf)
    return InvalidArgument("view_ranking must be kNearest or kRbf");
  if (config.view_candidates < 0 || config.view_candidates > kMaxViews) return InvalidArgument("view_candidates must be 0..64");
  if (!(config.switch_gain >= 0 && config.switch_gain < 1)) return InvalidArgument("switch_gain must be in [0, 1)");
  if (!(config.knot_rd_lambda >= 0 && config.knot_rd_lambda <= 1e6)) return InvalidArgument("knot_rd_lambda must be 0..1e6");
  if (!(config.knot_bits_per_frame >= 0 && config.knot_bits_per_frame <= kMaxKnotBitsPerFrame))
    return InvalidArgument("knot_bits_per_frame must be 0..1e6");
  if (!(config.face_weight >= 1 && config.face_weight <= 16)) return InvalidArgument("face_weight must be 1..16");
  if (config.knot_search_passes < 1 || config.knot_search_passes > kMaxKnotSearchPasses)
    return InvalidArgument("knot_search_passes must be 1.." + std::to_string(kMaxKnotSearchPasses));
  if (!(std::isfinite(config.target_kbps) && config.target_kbps < 1e6))
    return InvalidArgument("target_kbps out of range");
  // Written so that NaN fails too: no change is above a NaN scene_cut_threshold
  // (cuts were never detected), and NaN intervals made keyframe budgets NaN.
  if (!(config.min_keyframe_interval_s >= 0 && config.min_keyframe_interval_s <= 3600))
    return InvalidArgument("min_keyframe_interval_s must be 0..3600");
  if (!(config.first_keyframe_seconds >= 0 && config.first_keyframe_seconds <= 3600))
    return InvalidArgument("first_keyframe_seconds must be 0..3600");
  if (!(config.scene_cut_threshold >= 0 && config.scene_cut_threshold <= 1e9))
    return InvalidArgument("scene_cut_threshold must be 0..1e9");
  if (!(config.refresh_error >= 0 && config.refresh_error <= 1e9))
    return InvalidArgument("refresh_error must be 0..1e9");
  if (!(config.expected_duration_s >= 0 && config.expected_duration_s <= 1e7))
    return InvalidArgument("expected_duration_s out of range");
  if (config.packet_interval < 0 || config.packet_interval > int(kMaxSpan))
    return InvalidArgument("packet_interval must be 0..16");
  if (!(config.knot_refresh_s >= 0 && config.knot_refresh_s <= 3600)) return InvalidArgument("knot_refresh_s must be 0..3600");
  return std::unique_ptr<Encoder>(new EncoderImpl(config, source));
}

}  // namespace knotcast
