// What a receiver knows: the current view, where its knots are now, and the
// picture that results. The decoder is this state; the encoder keeps one too
// and feeds it its own packets (analysis by synthesis), so both sides always
// show the same picture.
#ifndef KNOTCAST_CODEC_RECEIVER_STATE_H_
#define KNOTCAST_CODEC_RECEIVER_STATE_H_

#include <algorithm>
#include <cstdint>
#include <memory>
#include <vector>

#include "knotcast/decoder.h"
#include "knotcast/image.h"
#include "knotcast/status.h"
#include "knotcast/stream.h"
#include "knot_coding.h"
#include "mesh.h"
#include "motion_history.h"

namespace knotcast {

// The triangles of a frame may cover at most this many times the picture
// (bounding boxes): an ordinary mesh covers it about twice.
constexpr double kMaxMeshCover = 6.0;

// RBF in time: a span whose blend weights leave [-0.25, 1.25] is in-betweened
// linearly instead (equal spans give -0.09..0.69).
constexpr double kMaxInbetweenOvershoot = 0.25;

// The tone of a picture (knot_coding.h Motion::tone): (128 + gain) / 128 x
// the warped view + offset, per channel B, G, R; identity until a packet sets one.
struct Tone {
  int32_t gain[3] = {0, 0, 0};
  int32_t offset[3] = {0, 0, 0};
  bool identity() const { return *this == Tone{}; }
  bool operator==(const Tone& o) const {
    return std::equal(gain, gain + 3, o.gain) && std::equal(offset, offset + 3, o.offset);
  }
  bool operator!=(const Tone& o) const { return !(*this == o); }
};

// The tone a knot packet leaves the receiver with: its own when it sets
// one, else the one it found.
Tone ToneAfter(const Motion& m, const Tone& found);
// `image` in the tone, every pixel through the receiver's integer table.
void ApplyToneTo(const Tone& tone, Image* image);

// A switch between two stored views cross-dissolves over this many frames
// after the switching one (bitstream version 5 on).
constexpr uint32_t kDissolveFrames = 3;

struct View {
  Image image;
  std::vector<IntPoint> knots;  // 1/8 pixel: border knots first, then tracked ones
  std::vector<Knot> knots_px;
  std::vector<Triangle> mesh;
  // Views of one family share their knots, one for one: a keyframe starts a
  // family and the view updates after it join it. A knot packet may switch
  // to any stored view of the family shown.
  uint32_t family = 0;
  int border = 0;  // knots[0..border) are the fixed border knots
};

// The fixed border knots of a width x height picture in 1/8 pixel: the four
// corners first (as Triangulate() wants), then the rest of each edge.
std::vector<IntPoint> BorderKnots(int width, int height, int per_edge);

class ReceiverState {
 public:
  ReceiverState(const StreamInfo& stream, const DecoderConfig& limits);

  // Applies the record of the next frame. An empty record is an in-between
  // frame of the current span, or, with no span under way, the same knots again.
  Status Apply(const uint8_t* data, size_t size);
  // No packet for this frame (lost, or refused): keep the knots where they
  // are; unless the frame was in the middle of a span, they may now be wrong.
  void Hold();
  // False from a record that may have moved the knots and was lost or
  // refused, until the next keyframe, or the last frame of the next knot
  // refresh's span, puts them right.
  bool knots_in_sync() const { return knots_in_sync_; }

  // The picture, rendered on first use after a change.
  const Image& picture();
  // What the receiver shows on the pixels whose x and y are multiples of
  // `grid`; other pixels are unspecified. Cheaper than picture().
  const Image& SampledPicture(int grid);
  bool has_view() const { return has_view_; }
  const View& view() const { return *view_; }
  uint32_t view_id() const { return view_id_; }
  // The view memory: slot `id`'s view, or null when the slot is empty.
  const View* stored_view(uint32_t id) const { return id < memory_.size() ? memory_[id].get() : nullptr; }
  uint32_t view_memory() const { return static_cast<uint32_t>(memory_.size()); }
  // Per slot, 1 + the frame whose record stored its view; 0 when empty. Both
  // sides number frames alike, so a receiver's list tells a sender which
  // views it holds.
  const std::vector<uint32_t>& stored_at() const { return stored_at_; }
  // Whether a knot packet may switch to slot `id`: it holds a view of the
  // family shown (the same knots).
  bool CanSwitchTo(uint32_t id) const {
    const View* v = stored_view(id);
    return has_view_ && v && v->family == view_->family && v->knots.size() == view_->knots.size();
  }
  // Shows stored view `id` from this frame on, cross-dissolving from the
  // view shown: what a knot packet naming it does first. The encoder calls
  // it before making that packet, so that the packet is made for the view it
  // will show. CanSwitchTo(id) must hold.
  void SwitchTo(uint32_t id);
  // Stored view `id` (CanSwitchTo) drawn at the current knots with the tone:
  // what a view update may predict from besides the picture shown.
  Image DrawStored(uint32_t id) const;
  // Whether stored view `id` drawn at the knots shown stays within the
  // drawing cap (kMaxMeshCover) through its own mesh: an update may predict
  // from it only then, as the receiver refuses the update otherwise.
  bool DrawableAtKnots(uint32_t id) const {
    const View* v = stored_view(id);
    return v && v->knots.size() == current_.size() && CheckFolding(*v, current_, current_).ok();
  }
  // Shows stored view `id` of other knots, its knots where they were in it:
  // what a knot refresh naming it does first (bitstream version 5), before
  // it moves them to the frame's. No dissolve: it is a cut back to a scene
  // seen before. The encoder calls it before making that refresh.
  void ShowAcross(uint32_t id);
  bool dissolving() const { return fading_ != nullptr; }  // a switch's cross-dissolve is under way
  const std::vector<IntPoint>& knots() const { return current_; }  // 1/8 pixel, like view().knots
  // The same knots in pixels (each knots() / kSubpixel): what the picture is warped to.
  const std::vector<Knot>& knots_px() const { return current_px_; }
  // Where the knots are at the end of the span under way (now, with none), in pixels.
  std::vector<Knot> SpanEndPx() const;
  bool span_pending() const { return span_done_ < span_total_; }
  int border_count() const { return border_count_; }
  IntPoint centre() const { return IntPoint{(stream_.width - 1) * 4, (stream_.height - 1) * 4}; }  // 1/8 pixel
  int quant_step() const { return quant_step_; }
  uint32_t frame_number() const { return frame_number_; }
  uint32_t sequence_gaps() const { return sequence_gaps_; }
  // The tone packets have set.
  const Tone& tone() const { return tone_; }
  // The AV1 set-up view updates decode with; empty when none was received since the keyframe.
  const std::vector<uint8_t>& update_setup() const { return update_setup_; }
  // What the next knot packet may predict from: the previous motion and up
  // to `basis_count` directions of the motion subspace.
  MotionReference Reference(size_t basis_count) const;

 private:
  Status ApplyKeyframe(const void* keyframe);
  Status ApplyMotion(const uint8_t* data, size_t size, bool refresh);
  Status ApplyViewUpdate(const void* update);
  void StepSpan();  // shows the next frame of the span under way
  void PlanInbetween(bool restart);  // anchors and weights of the span just begun
  Status CheckFolding(const View& view, const std::vector<IntPoint>& from, const std::vector<IntPoint>& to) const;
  // `view` through the stream's warp at the current knots into `out`, which holds its image.
  void Render(const View& view, Image* out, int grid) const;
  // `view`'s triangles back to front where the mesh folds at the current knots; empty when it does not fold.
  std::vector<Triangle> DepthOrder(const View& view) const;
  // What the receiver shows, into `out` (uncovered pixels: the view's own).
  void Draw(Image* out, int grid) const;
  void Invalidate() { picture_valid_ = false, sampled_grid_ = 0; }
  void StartFrame();  // a frame begins: the dissolve under way moves on
  void Store(uint32_t slot, std::shared_ptr<const View> view);

  StreamInfo stream_;
  DecoderConfig limits_;
  std::vector<std::shared_ptr<const View>> memory_;  // the view memory, stream_.view_memory slots
  std::vector<uint32_t> stored_at_;                  // per slot, 1 + the frame of its view's record
  std::shared_ptr<const View> view_;  // the view shown (also in memory_)
  std::shared_ptr<const View> fading_;  // the view a switch dissolves from, while it does
  uint32_t fade_start_ = 0;             // frame of the switch
  uint32_t families_ = 0;               // keyframes applied: the family of the next one
  bool has_view_ = false;
  uint32_t view_id_ = 0;
  int border_count_ = 0;
  int quant_step_ = 1;
  std::vector<IntPoint> current_;
  // The span under way: knots go from span_from_ to span_to_ over span_total_
  // frames, of which span_done_ are shown.
  std::vector<IntPoint> span_from_, span_to_;
  uint32_t span_total_ = 0, span_done_ = 0;
  // RBF in time: the knots at the last span ends and at this span's target,
  // with their frames, and the blend weights of the frames in between.
  struct Anchor {
    std::vector<IntPoint> knots;
    int64_t time;
  };
  std::vector<Anchor> anchors_;
  std::vector<double> span_weights_;  // 3 per in-between frame
  bool refresh_span_ = false;         // the span under way is a knot refresh's
  std::vector<Knot> current_px_;
  Image picture_;
  bool picture_valid_ = true;
  Image sampled_;
  int sampled_grid_ = 0;  // grid of the sampled picture, 0 when stale
  uint32_t frame_number_ = 0;  // frames seen, packets and losses
  uint32_t sequence_gaps_ = 0;
  bool knots_in_sync_ = true;
  MotionHistory history_;  // the knots' motion of each knot packet since the view or the last refresh
  std::vector<uint8_t> update_setup_;  // the AV1 set-up of view updates, as received since the keyframe
  // The tone of the picture, and as lookup tables per channel.
  Tone tone_;
  uint8_t tone_table_[3][256];
  void SetTone(const Tone& tone);
  void ApplyTone(Image* out, int grid) const;
};

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_RECEIVER_STATE_H_
