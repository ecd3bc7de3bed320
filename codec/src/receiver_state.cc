#include "receiver_state.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "knot_coding.h"
#include "knotcast/rbf.h"
#include "knotcast.pb.h"
#include "still_image.h"
#include "warp.h"

namespace knotcast {

std::vector<IntPoint> BorderKnots(int width, int height, int per_edge) {
  const int32_t w = (width - 1) * kSubpixel, h = (height - 1) * kSubpixel;
  std::vector<IntPoint> k = {{0, 0}, {w, 0}, {w, h}, {0, h}};
  for (int i = 1; i + 1 < per_edge; ++i) {
    const int32_t x = static_cast<int32_t>(int64_t(w) * i / (per_edge - 1));
    const int32_t y = static_cast<int32_t>(int64_t(h) * i / (per_edge - 1));
    k.push_back({x, 0});
    k.push_back({w, y});
    k.push_back({w - x, h});
    k.push_back({0, h - y});
  }
  return k;
}

namespace {

Tone ToneOf(const Motion& m) {
  Tone t;
  std::copy(m.gain, m.gain + 3, t.gain);
  std::copy(m.offset, m.offset + 3, t.offset);
  return t;
}

// A view of `image` with these knots (1/8 pixel): their mesh and their
// positions in pixels.
std::shared_ptr<const View> MakeView(Image image, std::vector<IntPoint> knots, uint32_t family, int border) {
  auto view = std::make_shared<View>();
  View& v = *view;
  v.family = family;
  v.border = border;
  v.image = std::move(image);
  v.knots = std::move(knots);
  v.mesh = Triangulate(v.knots);
  v.knots_px.resize(v.knots.size());
  for (size_t i = 0; i < v.knots.size(); ++i)
    v.knots_px[i] = Knot{v.knots[i].x / float(kSubpixel), v.knots[i].y / float(kSubpixel)};
  return view;
}

}  // namespace

ReceiverState::ReceiverState(const StreamInfo& stream, const DecoderConfig& limits)
    : stream_(stream),
      limits_(limits),
      memory_(stream.version >= 5 ? std::clamp<uint32_t>(stream.view_memory, 1, kMaxViews) : 1),
      stored_at_(memory_.size(), 0),
      view_(std::make_shared<View>()),
      picture_(stream.width, stream.height) {
  SetTone(Tone{});
}

void ReceiverState::StartFrame() {
  if (!fading_) return;
  Invalidate();  // the blend changes every frame
  if (frame_number_ - fade_start_ >= kDissolveFrames) fading_.reset();
}

void ReceiverState::Store(uint32_t slot, std::shared_ptr<const View> view) {
  memory_[slot] = view;
  stored_at_[slot] = frame_number_ + 1;
  view_ = std::move(view);
  view_id_ = slot;
  fading_.reset();  // a new picture shows at once: it is what the frame looks like
}

std::vector<Knot> ReceiverState::SpanEndPx() const {
  std::vector<Knot> out = current_px_;
  if (span_pending())
    for (size_t i = 0; i < span_to_.size(); ++i)
      out[border_count_ + i] = Knot{span_to_[i].x / float(kSubpixel), span_to_[i].y / float(kSubpixel)};
  return out;
}

void ReceiverState::ShowAcross(uint32_t id) {
  view_ = memory_[id];
  view_id_ = id;
  fading_.reset();
  border_count_ = view_->border;
  current_ = view_->knots;
  current_px_ = view_->knots_px;
  span_total_ = span_done_ = 0;
  refresh_span_ = false;
  anchors_.clear();
  history_.Clear();
  SetTone(Tone{});  // the view's own colours
  Invalidate();
}

Image ReceiverState::DrawStored(uint32_t id) const {
  const View& v = *memory_[id];
  Image out = v.image;
  Render(v, &out, 1);
  ApplyTone(&out, 1);
  return out;
}

void ReceiverState::SwitchTo(uint32_t id) {
  fading_ = view_;
  fade_start_ = frame_number_;
  view_ = memory_[id];
  view_id_ = id;
  Invalidate();
}

namespace {

void FillToneTable(const Tone& tone, uint8_t table[3][256]) {
  for (int c = 0; c < 3; ++c)
    for (int v = 0; v < 256; ++v) {
      // Integers only: (v (128 + gain) + 64) / 128 + offset, clamped.
      const int32_t out = (v * (128 + tone.gain[c]) + 64) / 128 + tone.offset[c];
      table[c][v] = static_cast<uint8_t>(std::clamp(out, 0, 255));
    }
}

// Every grid-th pixel of every grid-th row of `out` through the table.
void ApplyToneTable(const uint8_t table[3][256], int grid, Image* out) {
  const int step = std::max(1, grid);
  for (int y = 0; y < out->height; y += step) {
    uint8_t* row = out->row(y);
    for (int x = 0; x < out->width; x += step)
      for (int c = 0; c < 3; ++c) row[3 * x + c] = table[c][row[3 * x + c]];
  }
}

}  // namespace

Tone ToneAfter(const Motion& m, const Tone& found) { return m.tone ? ToneOf(m) : found; }

void ApplyToneTo(const Tone& tone, Image* image) {
  if (tone.identity()) return;
  uint8_t table[3][256];
  FillToneTable(tone, table);
  ApplyToneTable(table, 1, image);
}

void ReceiverState::SetTone(const Tone& tone) {
  tone_ = tone;
  FillToneTable(tone, tone_table_);
}

void ReceiverState::ApplyTone(Image* out, int grid) const {
  if (!tone_.identity()) ApplyToneTable(tone_table_, grid, out);
}

Status ReceiverState::Apply(const uint8_t* data, size_t size) {
  StartFrame();
  if (size == 0) {
    if (span_pending()) StepSpan();
    ++frame_number_;
    return Status::Ok();
  }
  if (size > std::min(limits_.max_packet_bytes, kMaxPacketBytes)) return Corrupt("packet larger than the limit");
  wire::Packet packet;
  if (!packet.ParseFromArray(data, static_cast<int>(size))) return Corrupt("packet does not parse");
  Status st;
  switch (packet.body_case()) {
    case wire::Packet::kKeyframe:
      st = ApplyKeyframe(&packet.keyframe());
      break;
    case wire::Packet::kParams:
      st = ApplyMotion(reinterpret_cast<const uint8_t*>(packet.params().data()), packet.params().size(), false);
      break;
    case wire::Packet::kKnotRefresh:
      st = ApplyMotion(reinterpret_cast<const uint8_t*>(packet.knot_refresh().data()), packet.knot_refresh().size(),
                       true);
      break;
    case wire::Packet::kViewUpdate:
      st = ApplyViewUpdate(&packet.view_update());
      break;
    default:
      st = Corrupt("packet of unknown kind");
  }
  if (!st.ok()) return st;
  ++frame_number_;
  return Status::Ok();
}

MotionReference ReceiverState::Reference(size_t basis_count) const {
  MotionReference ref;
  if (history_.empty()) return ref;
  ref.last = &history_.last();
  ref.last_span = history_.last_span();
  if (history_.size() >= 2) ref.before = &history_.before(), ref.before_span = history_.before_span();
  ref.basis = history_.Basis(std::min(basis_count, kMaxSubspace));
  return ref;
}

// A lost record: an in-between frame moves on as if it had come; otherwise
// hold. Records in the middle of a span are empty, so losing one costs
// nothing; any other lost record may have moved the knots.
void ReceiverState::Hold() {
  StartFrame();
  if (span_pending()) {
    StepSpan();
  } else {
    knots_in_sync_ = false;
    anchors_.clear();  // the knots' path has a gap
  }
  ++frame_number_;
}

namespace {
// a / b rounded to nearest, halves away from zero; b > 0.
int64_t RoundDiv(int64_t a, int64_t b) { return a >= 0 ? (a + b / 2) / b : -((-a + b / 2) / b); }
}  // namespace

void ReceiverState::StepSpan() {
  ++span_done_;
  if (span_done_ >= span_total_ && refresh_span_) knots_in_sync_ = true, refresh_span_ = false;
  // RBF in time: a fixed blend of the three anchors' knots for this frame,
  // within the bounds every packet is held to; otherwise on straight lines.
  const double* w = !span_weights_.empty() && span_done_ < span_total_ && anchors_.size() == 3
                        ? &span_weights_[3 * (span_done_ - 1)]
                        : nullptr;
  const double lx = double(stream_.width) * kSubpixel, ly = double(stream_.height) * kSubpixel;
  for (size_t i = 0; i < span_to_.size(); ++i) {
    IntPoint& k = current_[border_count_ + i];
    if (w) {
      const IntPoint &a = anchors_[0].knots[i], &b = anchors_[1].knots[i], &c = anchors_[2].knots[i];
      k.x = static_cast<int32_t>(std::llround(std::clamp(w[0] * a.x + w[1] * b.x + w[2] * c.x, -lx, 2 * lx)));
      k.y = static_cast<int32_t>(std::llround(std::clamp(w[0] * a.y + w[1] * b.y + w[2] * c.y, -ly, 2 * ly)));
    } else {
      const int64_t dx = int64_t(span_to_[i].x) - span_from_[i].x, dy = int64_t(span_to_[i].y) - span_from_[i].y;
      k.x = static_cast<int32_t>(span_from_[i].x + RoundDiv(dx * span_done_, span_total_));
      k.y = static_cast<int32_t>(span_from_[i].y + RoundDiv(dy * span_done_, span_total_));
    }
    current_px_[border_count_ + i] = Knot{k.x / float(kSubpixel), k.y / float(kSubpixel)};
  }
  Invalidate();
}

Status ReceiverState::ApplyKeyframe(const void* keyframe_ptr) {
  const auto& kf = *static_cast<const wire::Keyframe*>(keyframe_ptr);
  if (kf.view_id() >= memory_.size()) return Corrupt("keyframe names a view beyond the stream's view memory");
  if (kf.border_per_edge() < 2 || kf.border_per_edge() > uint32_t(kMaxBorderPerEdge))
    return Corrupt("keyframe border knot count out of range");
  if (kf.knot_count() > uint32_t(std::min(limits_.max_knots, kMaxKnots)))
    return Corrupt("keyframe has more knots than the limit");
  if (kf.quant_step() < 1 || kf.quant_step() > kMaxQuantStep) return Corrupt("keyframe quantiser step out of range");
  const int32_t lx = (stream_.width - 1) * kSubpixel, ly = (stream_.height - 1) * kSubpixel;
  auto tracked =
      DecodeViewKnots(std::vector<uint8_t>(kf.knots().begin(), kf.knots().end()), kf.knot_count(), lx, ly, stream_.version);
  if (!tracked.ok()) return tracked.status();
  if (kf.image_scale() > uint32_t(kMaxImageScale)) return Corrupt("keyframe picture scale out of range");
  auto image = DecodePicture(std::vector<uint8_t>(kf.image().begin(), kf.image().end()), kf.image_codec(),
                             std::max<int>(1, static_cast<int>(kf.image_scale())), stream_.width, stream_.height);
  if (!image.ok()) return image.status();

  std::vector<IntPoint> knots = BorderKnots(stream_.width, stream_.height, static_cast<int>(kf.border_per_edge()));
  border_count_ = static_cast<int>(knots.size());
  knots.insert(knots.end(), tracked->begin(), tracked->end());
  Store(kf.view_id(), MakeView(std::move(image.value()), std::move(knots), families_++, border_count_));
  has_view_ = true;
  quant_step_ = static_cast<int>(kf.quant_step());
  current_ = view_->knots;
  current_px_ = view_->knots_px;
  span_total_ = span_done_ = 0;
  knots_in_sync_ = true;
  refresh_span_ = false;
  anchors_.clear();
  history_.Clear();
  update_setup_.clear();  // the first update of a view brings its own: one lost with an update is not needed
  SetTone(Tone{});        // the new picture has the colours of its frame
  picture_ = view_->image;
  picture_valid_ = true;
  sampled_grid_ = 0;
  return Status::Ok();
}

Status ReceiverState::ApplyMotion(const uint8_t* data, size_t size, bool refresh) {
  if (!has_view_) return Corrupt("parameter packet before any keyframe");
  // Version 5: a knot refresh may name a stored view of other knots (a
  // scene seen before); it is shown from its own knots, on a copy until the
  // packet is known to be good.
  if (refresh && stream_.version >= 5) {
    auto named = PeekMotionView(data, size, stream_.version, view_id_, stream_.packet_interval);
    if (!named.ok()) return named.status();
    if (*named != view_id_ && stored_view(*named) && !CanSwitchTo(*named)) {
      ReceiverState next = *this;
      next.ShowAcross(*named);
      KNOTCAST_RETURN_IF_ERROR(next.ApplyMotion(data, size, true));
      *this = std::move(next);
      return Status::Ok();
    }
  }
  const size_t tracked = current_.size() - border_count_;
  auto motion = DecodeMotion(data, size, tracked, stream_.version, view_id_, false, stream_.packet_interval);
  if (!motion.ok()) return motion.status();
  // Version 5: a packet may show another stored view of the same knots.
  const bool switching = motion->view_id != view_id_;
  if (switching && (stream_.version < 5 || !CanSwitchTo(motion->view_id)))
    return Corrupt("parameter packet names a view the receiver does not hold for these knots");
  const View& view = switching ? *memory_[motion->view_id] : *view_;
  // A refresh must not depend on the history: after a loss that is what differs.
  if (refresh && UsesHistory(*motion)) return Corrupt("knot refresh predicts from the history");
  const MotionReference ref = Reference(motion->subspace.size());
  if (!CheckReference(*motion, ref, tracked)) return Corrupt("parameter packet predicts from a history the receiver lacks");
  // A packet that interrupts a span (its last records were lost) starts from
  // where that span was going.
  const bool interrupted = span_pending();
  if (interrupted) {
    span_done_ = span_total_ - 1;
    StepSpan();
  }
  if (motion->sequence != (frame_number_ & ((1u << kSequenceBits) - 1))) ++sequence_gaps_;
  // Knots may leave the picture a little (a head turning out of frame) but
  // not without bound: the warp's fixed-point arithmetic relies on it.
  const int64_t lx = int64_t(stream_.width) * kSubpixel, ly = int64_t(stream_.height) * kSubpixel;
  // A refresh moves the view's own knots; other packets the knots as they are.
  std::vector<IntPoint> next = refresh ? view.knots : current_;
  for (size_t i = 0; i < tracked; ++i) {
    IntPoint& k = next[border_count_ + i];
    const IntPoint pred = PredictDisplacement(*motion, ref, i, k, centre(), quant_step_);
    const int64_t dx = pred.x + int64_t(motion->steps[i].x) * quant_step_;
    const int64_t dy = pred.y + int64_t(motion->steps[i].y) * quant_step_;
    const int64_t x = k.x + dx, y = k.y + dy;
    if (x < -lx || x > 2 * lx || y < -ly || y > 2 * ly) return Corrupt("parameter packet moves a knot far outside the picture");
    k = IntPoint{int32_t(x), int32_t(y)};
  }
  KNOTCAST_RETURN_IF_ERROR(CheckFolding(view, current_, next));
  // A dissolve draws the view it fades from at these knots too, through its
  // own mesh: its cost is held to the same limit (found in review).
  if (const View* fading = switching ? view_.get() : fading_.get(); fading && fading != &view)
    KNOTCAST_RETURN_IF_ERROR(CheckFolding(*fading, current_, next));
  if (switching) SwitchTo(motion->view_id);
  span_from_.assign(current_.begin() + border_count_, current_.end());
  span_to_.assign(next.begin() + border_count_, next.end());
  if (refresh) {
    history_.Clear();
  } else {
    std::vector<IntPoint> moved(tracked);
    for (size_t i = 0; i < tracked; ++i)
      moved[i] = IntPoint{span_to_[i].x - span_from_[i].x, span_to_[i].y - span_from_[i].y};
    history_.Add(moved, motion->span);
  }
  if (motion->tone) SetTone(ToneOf(*motion));
  span_total_ = motion->span;
  span_done_ = 0;
  // A refresh's span starts from wherever this receiver is, which after a
  // loss is not where the sender is: its frames are linear, the spline
  // starts again from its target, and the knots are exact from its end.
  refresh_span_ = refresh;
  PlanInbetween(interrupted || refresh);
  StepSpan();
  return Status::Ok();
}

// The knots move first (a span of one frame), then the view becomes the
// decoded picture with the knots where they now are, its mesh triangulated
// again. All on a copy: a refused update leaves the receiver as it was.
Status ReceiverState::ApplyViewUpdate(const void* update_ptr) {
  const auto& u = *static_cast<const wire::ViewUpdate*>(update_ptr);
  if (stream_.version < 4) return Corrupt("view update in a stream older than version 4");
  if (!has_view_) return Corrupt("view update before any keyframe");
  if (u.view_id() != view_id_) return Corrupt("view update names a view the receiver does not show");
  const uint32_t slot = stream_.version >= 5 ? u.stored_as() : u.view_id();
  if (slot >= memory_.size()) return Corrupt("view update stores beyond the stream's view memory");
  if (span_pending()) return Corrupt("view update in the middle of a span");
  if (u.image_scale() > uint32_t(kMaxImageScale)) return Corrupt("view update scale out of range");
  const int scale = std::max<int>(1, static_cast<int>(u.image_scale()));
  if (scale > 1 && std::min(ScaledSize(stream_.width, scale), ScaledSize(stream_.height, scale)) < 8)
    return Corrupt("view update scale leaves too small a picture");
  const std::vector<uint8_t> setup = u.setup().empty() ? update_setup_
                                                       : std::vector<uint8_t>(u.setup().begin(), u.setup().end());
  if (setup.empty()) return Corrupt("view update without the AV1 set-up it needs");
  ReceiverState next = *this;
  if (!u.motion().empty()) {
    KNOTCAST_RETURN_IF_ERROR(
        next.ApplyMotion(reinterpret_cast<const uint8_t*>(u.motion().data()), u.motion().size(), false));
    if (next.span_pending()) return Corrupt("view update's knot packet spans more than its frame");
  }
  std::vector<Image> extra;
  if (u.extra_reference() != 0) {
    const uint32_t id = u.extra_reference() - 1;
    if (stream_.version < 5 || id == next.view_id_ || !next.CanSwitchTo(id))
      return Corrupt("view update predicts from a view the receiver does not hold for these knots");
    // It is drawn at the knots shown, through its own mesh.
    KNOTCAST_RETURN_IF_ERROR(next.CheckFolding(*next.memory_[id], next.current_, next.current_));
    extra.push_back(scale > 1 ? Shrink(next.DrawStored(id), scale) : next.DrawStored(id));
  }
  auto image = DecodeInter(setup, std::vector<uint8_t>(u.image().begin(), u.image().end()),
                           scale > 1 ? Shrink(next.picture(), scale) : next.picture(), extra);
  if (!image.ok()) return image.status();
  if (scale > 1) image = EnlargePicture(image.value(), stream_.width, stream_.height);
  // The view's knots must lie in the picture (the mesh's hull is its corners).
  const int32_t lx = (stream_.width - 1) * kSubpixel, ly = (stream_.height - 1) * kSubpixel;
  std::vector<IntPoint> knots = next.current_;
  for (IntPoint& k : knots) k = IntPoint{std::clamp(k.x, 0, lx), std::clamp(k.y, 0, ly)};
  next.Store(slot, MakeView(std::move(image.value()), std::move(knots), view_->family, border_count_));
  next.current_ = next.view_->knots;
  next.current_px_ = next.view_->knots_px;
  next.anchors_.clear();  // the in-betweening starts again from the new view
  next.picture_ = next.view_->image;
  next.picture_valid_ = true;
  next.sampled_grid_ = 0;
  next.update_setup_ = setup;
  next.SetTone(Tone{});
  *this = std::move(next);
  return Status::Ok();
}

// The anchors of the RBF in time are the knots at the ends of the last two
// spans and this span's target, at their frames; they must follow each other
// without a gap (a loss, an interrupted span or a new view starts afresh,
// and the first span after that is linear). The blend weights of each frame
// of the span are the cardinal functions of a 1-D polyharmonic (r^3) spline
// with a linear term through the anchors' times.
void ReceiverState::PlanInbetween(bool restart) {
  span_weights_.clear();
  if (stream_.inbetween != InbetweenKind::kRbfTime) return;
  const int64_t from_time = int64_t(frame_number_) - 1, to_time = from_time + span_total_;
  if (restart) {
    anchors_.assign(1, Anchor{span_to_, to_time});
    return;
  }
  if (anchors_.empty() || anchors_.back().time != from_time || anchors_.back().knots != span_from_)
    anchors_.assign(1, Anchor{span_from_, from_time});
  if (anchors_.size() == 3) anchors_.erase(anchors_.begin());
  anchors_.push_back(Anchor{span_to_, to_time});
  if (anchors_.size() < 3 || span_total_ < 2) return;
  RbfSamples times;
  times.dims = 1, times.outputs = 3;
  for (int k = 0; k < 3; ++k) {
    times.x.push_back(double(anchors_[k].time - from_time));
    for (int o = 0; o < 3; ++o) times.y.push_back(o == k ? 1.0 : 0.0);
  }
  RbfSettings settings;
  settings.kernel = RbfKernel::kPolyharmonic3;
  settings.polynomial = RbfPolynomial::kLinear;
  settings.scale_inputs = false;
  auto spline = RbfModel::Fit(times, settings);
  if (!spline.ok()) return;
  span_weights_.resize(3 * size_t(span_total_ - 1));
  for (uint32_t j = 1; j < span_total_; ++j) {
    const double t = double(j);
    double* w = &span_weights_[3 * (j - 1)];
    spline->Evaluate(&t, w);
    // Very uneven spans (one frame, then sixteen) make the spline swing far
    // beyond the knots it passes through: those spans go linear, so the
    // frames in between stay near the boxes the fold check measured.
    for (int k = 0; k < 3; ++k)
      if (!(w[k] >= -kMaxInbetweenOvershoot && w[k] <= 1 + kMaxInbetweenOvershoot)) {
        span_weights_.clear();
        return;
      }
  }
}

// Every frame of a span draws each triangle within the box that holds its
// corners at both ends of the span. A mesh folded over and over would make
// one small packet cost seconds to draw, so the boxes' total is capped.
Status ReceiverState::CheckFolding(const View& view, const std::vector<IntPoint>& from,
                                   const std::vector<IntPoint>& to) const {
  const int64_t w = int64_t(stream_.width) * kSubpixel, h = int64_t(stream_.height) * kSubpixel;
  const double limit = kMaxMeshCover * double(w) * double(h);
  double total = 0;
  for (const Triangle& t : view.mesh) {
    int64_t x0 = w, y0 = h, x1 = 0, y1 = 0;
    for (const std::vector<IntPoint>* side : {&from, &to})
      for (uint16_t v : {t.a, t.b, t.c}) {
        const IntPoint& p = (*side)[v];
        x0 = std::min<int64_t>(x0, p.x), y0 = std::min<int64_t>(y0, p.y);
        x1 = std::max<int64_t>(x1, p.x), y1 = std::max<int64_t>(y1, p.y);
      }
    x0 = std::max<int64_t>(x0, 0), y0 = std::max<int64_t>(y0, 0), x1 = std::min(x1, w), y1 = std::min(y1, h);
    if (x1 > x0 && y1 > y0) total += double(x1 - x0) * double(y1 - y0);
  }
  if (total > limit) return Corrupt("parameter packet folds the mesh beyond the limit");
  return Status::Ok();
}

const Image& ReceiverState::picture() {
  if (!picture_valid_) {
    Draw(&picture_, 1);
    picture_valid_ = true;
  }
  return picture_;
}

const Image& ReceiverState::SampledPicture(int grid) {
  if (picture_valid_ || grid <= 1) return picture();
  if (sampled_grid_ != grid) {
    if (sampled_.width != picture_.width || sampled_.height != picture_.height) sampled_ = Image(picture_.width, picture_.height);
    Draw(&sampled_, grid);
    sampled_grid_ = grid;
  }
  return sampled_;
}

void ReceiverState::Draw(Image* out, int grid) const {
  std::memcpy(out->pixels.data(), view_->image.pixels.data(), out->pixels.size());
  Render(*view_, out, grid);
  if (fading_) {
    // The switch's frame shows 1 part of the new view in kDissolveFrames + 1,
    // each frame after it one part more (integers: both sides agree).
    Image old = fading_->image;
    Render(*fading_, &old, grid);
    const uint32_t parts = kDissolveFrames + 1;
    const uint32_t a = std::clamp<uint32_t>(frame_number_ - fade_start_, 1, kDissolveFrames);
    const int step = std::max(1, grid);
    for (int y = 0; y < out->height; y += step) {
      uint8_t* row = out->row(y);
      const uint8_t* from = old.row(y);
      for (int x = 0; x < out->width; x += step)
        for (int c = 0; c < 3; ++c)
          row[3 * x + c] = static_cast<uint8_t>((row[3 * x + c] * a + from[3 * x + c] * (parts - a) + parts / 2) / parts);
    }
  }
  ApplyTone(out, grid);
}

// Where the mesh folds (a head turning: triangles on the far side shrink and
// turn over), the triangles are drawn back to front, so that what is in
// front covers what it hides rather than the order of the mesh deciding.
// Depth is the triangle's area now over its area in the view: turned over
// (negative) at the back, then squeezed, then stretched in front. Integer
// areas, a stable order: both sides draw alike. A mesh that does not fold is
// drawn as it is (bitstream version 5 on; before, always as it is).
std::vector<Triangle> ReceiverState::DepthOrder(const View& view) const {
  std::vector<std::pair<double, size_t>> depth(view.mesh.size());
  bool folded = false;
  for (size_t i = 0; i < view.mesh.size(); ++i) {
    const Triangle& t = view.mesh[i];
    const int64_t before = Orient(view.knots[t.a], view.knots[t.b], view.knots[t.c]);
    const int64_t now = Orient(current_[t.a], current_[t.b], current_[t.c]);
    folded |= now < 0;
    depth[i] = {before > 0 ? double(now) / double(before) : 0.0, i};
  }
  if (!folded) return {};
  std::stable_sort(depth.begin(), depth.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  std::vector<Triangle> order(view.mesh.size());
  for (size_t i = 0; i < depth.size(); ++i) order[i] = view.mesh[depth[i].second];
  return order;
}

void ReceiverState::Render(const View& view, Image* out, int grid) const {
  // The spline exists for any knots that are not all on one line; the mesh
  // is drawn in the rare case they are, so a picture is always there.
  if (stream_.warp == WarpKind::kThinPlateSpline && WarpTps(view.image, view.knots_px, current_px_, out, grid)) return;
  const std::vector<Triangle> ordered = stream_.version >= 5 ? DepthOrder(view) : std::vector<Triangle>();
  WarpMesh(view.image, view.knots_px, current_px_, ordered.empty() ? view.mesh : ordered, out, grid);
}

}  // namespace knotcast
