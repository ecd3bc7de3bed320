#include "knotcast/tracker.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <vector>

#include "knotcast/rbf.h"
#include "face_detect.h"
#include <opencv2/imgproc.hpp>
#include <opencv2/objdetect.hpp>
#include <opencv2/video/tracking.hpp>

namespace knotcast {

const char* DefaultFaceCascadePath() { return "/usr/share/opencv4/haarcascades/haarcascade_frontalface_default.xml"; }

namespace {

constexpr int kNeighbours = 4;  // neighbours whose motion re-predicts a lost knot
// Knots off the face are at least diagonal / kSpacingDivisor apart.
constexpr double kSpacingDivisor = 16.0;
// Frames wider than this are tracked shrunk by an integer factor to about this width.
constexpr int kTrackWidth = 360;
// An anchored position further than this from the frame-to-frame one is not trusted, pixels.
constexpr double kMaxAnchorShift = 1.5;
// The motion field's smoothing is chosen by cross-validation over five
// candidates every this many frames (and after every seed); in between the
// last choice's leave-one-out residuals are computed directly, at a fifth of
// the cost. The knots move little in a few frames, nor does the best choice.
constexpr int kSmoothingRefresh = 8;

class TrackerImpl final : public Tracker {
 public:
  explicit TrackerImpl(const TrackerConfig& c) : config_(c) {
    if (!config_.detect_face) return;
    const std::string path = config_.face_cascade.empty() ? DefaultFaceCascadePath() : config_.face_cascade;
    if (!std::ifstream(path).good()) {
      warning_ = "face cascade " + path + " not found (install opencv-data); knots are spread over the whole frame";
      return;
    }
    try {
      if (!cascade_.load(path)) warning_ = "face cascade " + path + " does not load; knots are spread over the whole frame";
    } catch (const cv::Exception&) {
      warning_ = "face cascade " + path + " does not load; knots are spread over the whole frame";
    }
  }

  Result<KnotSet> Track(const FrameView& frame) override;
  Result<KnotSet> Reseed(const FrameView& frame) override;
  Result<KnotSet> Relocate(const FrameView& view, const std::vector<Knot>& knots, const FrameView& frame) override;
  FaceBox face() const override { return face_; }
  const std::string& warning() const override { return warning_; }

 private:
  Status Grey(const FrameView& frame, cv::Mat* grey);
  void Seed(const cv::Mat& grey);
  KnotSet Report() const;
  // Moves lost knots (and, with Repair::kRbf, outliers, which become lost)
  // from points_ to where the good knots' motion says; `width` is the
  // tracked picture's.
  void RepairNeighbours(const std::vector<uint8_t>& lost, std::vector<cv::Point2f>* next) const;
  std::vector<std::pair<float, size_t>> NearestGood(size_t i, const std::vector<uint8_t>& excluded) const;
  bool RepairRbf(std::vector<uint8_t>* lost, std::vector<cv::Point2f>* next, int width);
  int Levels() const { return std::clamp(config_.pyramid_levels, 0, 6); }
  cv::Size Window() const {
    const int w = std::clamp(config_.window | 1, 5, 63);
    return cv::Size(w, w);
  }
  std::vector<cv::Mat> Pyramid(const cv::Mat& grey) const {
    std::vector<cv::Mat> p;
    cv::buildOpticalFlowPyramid(grey, p, Window(), Levels());
    return p;
  }
  // LK of `from` from pyramid `a` to pyramid `b`, and back from where each
  // point landed (`next`): which are lost (failed either way, off the
  // picture, back further than max_fb_error from where they started).
  std::vector<uint8_t> FollowBothWays(const std::vector<cv::Mat>& a, const std::vector<cv::Mat>& b,
                                      const std::vector<cv::Point2f>& from, cv::Size picture,
                                      std::vector<cv::Point2f>* next) const;
  // The knots tracked: lost ones (already repaired) flagged, all clamped into the picture.
  void Settle(const std::vector<uint8_t>& lost, std::vector<cv::Point2f> next, cv::Size picture);

  TrackerConfig config_;
  cv::CascadeClassifier cascade_;
  std::string warning_;
  FaceBox face_;
  std::vector<cv::Mat> pyramid_;
  std::vector<cv::Mat> seed_pyramid_;   // the picture the knots were seeded on (the view)
  std::vector<cv::Point2f> seed_points_;
  std::vector<cv::Point2f> points_;
  std::vector<uint8_t> repaired_;
  std::vector<uint8_t> on_face_;  // per knot, from the seeding; empty after a relocation
  uint32_t generation_ = 0;
  // RepairRbf's smoothing, chosen at smoothing_generation_, kept for smoothing_age_ more frames.
  double smoothing_ = 0;
  int smoothing_age_ = 0;
  uint32_t smoothing_generation_ = 0;
  bool seeded_ = false;
  int scale_ = 1;  // the tracking picture is the frame shrunk by this factor
};

Status TrackerImpl::Grey(const FrameView& frame, cv::Mat* grey) {
  if (!frame.data || frame.width < 16 || frame.height < 16 || frame.stride < 3 * frame.width)
    return InvalidArgument("tracker: bad frame");
  const cv::Mat bgr(frame.height, frame.width, CV_8UC3, const_cast<uint8_t*>(frame.data), size_t(frame.stride));
  if (!seeded_) scale_ = std::max(1, frame.width / kTrackWidth);
  if (scale_ == 1) {
    cv::cvtColor(bgr, *grey, cv::COLOR_BGR2GRAY);
  } else {
    cv::Mat full;
    cv::cvtColor(bgr, full, cv::COLOR_BGR2GRAY);
    cv::resize(full, *grey, cv::Size(frame.width / scale_, frame.height / scale_), 0, 0, cv::INTER_AREA);
  }
  return Status::Ok();
}

KnotSet TrackerImpl::Report() const {
  KnotSet s;
  s.knots.reserve(points_.size());
  // Pixel centres of the tracking picture back to those of the frame.
  const float f = float(scale_);
  for (const auto& p : points_) s.knots.push_back(Knot{(p.x + 0.5f) * f - 0.5f, (p.y + 0.5f) * f - 0.5f});
  s.repaired = repaired_;
  s.generation = generation_;
  s.on_face = on_face_;
  return s;
}

void TrackerImpl::Seed(const cv::Mat& grey) {
  const int w = grey.cols, h = grey.rows;
  FaceBox face;  // in the tracking picture
  if (!cascade_.empty()) {
    // Detect on a picture about 240 pixels wide, for faces that fill a good
    // part of it: faces in calls are large.
    if (const auto f = LargestFace(cascade_, grey, FaceSearch{240, 1.15, 7})) face = FaceBox{f->x, f->y, f->width, f->height};
  }
  face_ = FaceBox{face.x * scale_, face.y * scale_, face.width * scale_, face.height * scale_};
  // Corners are looked for on a picture at most ~360 pixels wide: seeding is
  // then cheap at any size, and a seed's exact position does not matter (the
  // view's knot is wherever the tracker starts it).
  const int f = std::max(1, w / 360);
  cv::Mat small = grey;
  if (f > 1) cv::resize(grey, small, cv::Size(w / f, h / f), 0, 0, cv::INTER_AREA);
  const int sw = small.cols, sh = small.rows;
  // Keep clear of the frame edge, where the codec's fixed border knots are.
  const int margin = std::max(2, std::min(w, h) / 40 / f);
  const cv::Rect inner(margin, margin, sw - 2 * margin, sh - 2 * margin);
  cv::Mat mask(sh, sw, CV_8U, cv::Scalar(0));
  mask(inner).setTo(255);
  std::vector<cv::Point2f> found;
  const int total = std::clamp(config_.max_knots, 4, kMaxKnots);
  if (face.width > 0) {
    // The face, a little larger than the detector's box, gets most knots.
    cv::Rect box((face.x - face.width / 8) / f, (face.y - face.height / 8) / f, face.width * 5 / 4 / f,
                 face.height * 5 / 4 / f);
    box &= inner;
    cv::Mat face_mask(sh, sw, CV_8U, cv::Scalar(0));
    if (box.area() > 0) face_mask(box).setTo(255);
    const int n_face = static_cast<int>(std::lround(total * std::clamp(config_.face_share, 0.0, 1.0)));
    if (n_face > 0 && box.area() > 0)
      cv::goodFeaturesToTrack(small, found, n_face, config_.quality_level, std::max(2.0, box.width / 12.0), face_mask);
  }
  const size_t on_face = found.size();  // the face's knots come first
  std::vector<cv::Point2f> rest;
  const int n_rest = total - static_cast<int>(found.size());
  const double spacing = std::max(3.0, std::hypot(sw, sh) / kSpacingDivisor);
  for (const auto& p : found) cv::circle(mask, p, int(spacing / 2), cv::Scalar(0), -1);
  if (n_rest > 0) cv::goodFeaturesToTrack(small, rest, n_rest, config_.quality_level, spacing, mask);
  found.insert(found.end(), rest.begin(), rest.end());
  // A dark or flat picture has few strong corners: the rest of the knots go
  // to weaker ones, closer together, so a view has the knots asked for.
  if (found.size() < size_t(total)) {
    for (const auto& p : rest) cv::circle(mask, p, int(spacing / 2), cv::Scalar(0), -1);
    std::vector<cv::Point2f> weak;
    cv::goodFeaturesToTrack(small, weak, total - static_cast<int>(found.size()), config_.quality_level / 10,
                            std::max(2.0, spacing / 2), mask);
    found.insert(found.end(), weak.begin(), weak.end());
  }
  points_.clear();
  for (const auto& p : found) points_.emplace_back((p.x + 0.5f) * f - 0.5f, (p.y + 0.5f) * f - 0.5f);
  repaired_.assign(points_.size(), 0);
  on_face_.assign(points_.size(), 0);
  std::fill(on_face_.begin(), on_face_.begin() + std::min(on_face, on_face_.size()), uint8_t{1});
  pyramid_ = Pyramid(grey);
  seed_pyramid_ = pyramid_;
  seed_points_ = points_;
  ++generation_;
  seeded_ = true;
}

Result<KnotSet> TrackerImpl::Reseed(const FrameView& frame) {
  cv::Mat grey;
  KNOTCAST_RETURN_IF_ERROR(Grey(frame, &grey));
  Seed(grey);
  return Report();
}

Result<KnotSet> TrackerImpl::Relocate(const FrameView& view, const std::vector<Knot>& knots, const FrameView& frame) {
  if (view.width != frame.width || view.height != frame.height) return InvalidArgument("tracker: view and frame differ in size");
  cv::Mat view_grey, grey;
  KNOTCAST_RETURN_IF_ERROR(Grey(view, &view_grey));
  KNOTCAST_RETURN_IF_ERROR(Grey(frame, &grey));
  std::vector<cv::Mat> view_pyramid = Pyramid(view_grey), pyramid = Pyramid(grey);
  // Frame pixel centres to the tracking picture's.
  const float f = float(scale_);
  std::vector<cv::Point2f> from;
  from.reserve(knots.size());
  for (const Knot& k : knots) from.emplace_back((k.x + 0.5f) / f - 0.5f, (k.y + 0.5f) / f - 0.5f);
  points_ = from;
  repaired_.assign(from.size(), 0);
  on_face_.clear();  // the encoder has the view's from its keyframe
  if (!from.empty()) {
    std::vector<cv::Point2f> next;
    const std::vector<uint8_t> lost = FollowBothWays(view_pyramid, pyramid, from, grey.size(), &next);
    RepairNeighbours(lost, &next);
    Settle(lost, std::move(next), grey.size());
  }
  // Tracking goes on from the frame, anchored to the view's picture.
  seed_pyramid_ = std::move(view_pyramid);
  seed_points_ = std::move(from);
  pyramid_ = std::move(pyramid);
  ++generation_;
  seeded_ = true;
  return Report();
}

Result<KnotSet> TrackerImpl::Track(const FrameView& frame) {
  cv::Mat grey;
  KNOTCAST_RETURN_IF_ERROR(Grey(frame, &grey));
  if (!seeded_ || grey.size() != pyramid_[0].size()) {
    Seed(grey);
    return Report();
  }
  std::vector<cv::Mat> pyramid = Pyramid(grey);
  if (points_.empty()) {
    pyramid_ = std::move(pyramid);
    return Report();
  }
  std::vector<cv::Point2f> next;
  std::vector<uint8_t> lost = FollowBothWays(pyramid_, pyramid, points_, grey.size(), &next);
  const size_t n = points_.size();
  const size_t n_lost = std::count(lost.begin(), lost.end(), uint8_t{1});
  // Anchor: refine each good knot against the seed picture, starting from
  // where frame-to-frame tracking put it. Errors then do not pile up from
  // frame to frame, and the knot lands where the view's own texture matches,
  // which is what the warp needs. Kept only where it agrees with the
  // frame-to-frame result (a changed appearance makes it unreliable).
  if (config_.anchor_to_seed && !seed_pyramid_.empty()) {
    std::vector<cv::Point2f> anchored = next;
    std::vector<uint8_t> ok_anchor;
    // The guess is within a pixel or two (no more is kept): the finest level and a few iterations do.
    // (No error output: OpenCV then skips a window's pass a point.)
    const cv::TermCriteria refine(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 10, 0.02);
    cv::calcOpticalFlowPyrLK(seed_pyramid_, pyramid, seed_points_, anchored, ok_anchor, cv::noArray(), Window(), 0,
                             refine, cv::OPTFLOW_USE_INITIAL_FLOW);
    for (size_t i = 0; i < n; ++i) {
      const cv::Point2f& a = anchored[i];
      const bool inside = a.x >= 0 && a.y >= 0 && a.x <= grey.cols - 1 && a.y <= grey.rows - 1;
      if (!lost[i] && ok_anchor[i] && inside && std::hypot(a.x - next[i].x, a.y - next[i].y) <= kMaxAnchorShift)
        next[i] = a;
    }
  }
  pyramid_ = std::move(pyramid);
  if (n_lost > config_.reseed_fraction * n) {
    Seed(grey);
    return Report();
  }
  // Nothing is dropped: a lost knot is put where the others' motion says,
  // so the mesh stays whole.
  if (config_.repair != TrackerConfig::Repair::kRbf || !RepairRbf(&lost, &next, grey.cols))
    RepairNeighbours(lost, &next);
  Settle(lost, std::move(next), grey.size());
  return Report();
}

std::vector<uint8_t> TrackerImpl::FollowBothWays(const std::vector<cv::Mat>& a, const std::vector<cv::Mat>& b,
                                                 const std::vector<cv::Point2f>& from, cv::Size picture,
                                                 std::vector<cv::Point2f>* next) const {
  // A few hundredths of a tracking pixel is far below the knot step (3/4
  // pixel at 240 wide, 2 1/4 at 720), and the anchoring refines good knots
  // again: 20 iterations to 0.03 cost less than 30 to 0.01 and track as well.
  const cv::TermCriteria crit(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 20, 0.03);
  std::vector<uint8_t> ok_fwd, ok_back;
  // No error output: OpenCV then skips a window's pass a point at the last
  // level. (It also clears the status of a point that ends more than a window
  // off the picture, which is lost here anyway: outside the picture, or back
  // far from where it started.)
  cv::calcOpticalFlowPyrLK(a, b, from, *next, ok_fwd, cv::noArray(), Window(), Levels(), crit);
  // The way back starts from the forward start: where a knot was followed
  // well the answer is within a pixel of it, so the finest level and a few
  // iterations tell (one that needs more did not come back).
  std::vector<cv::Point2f> back = from;
  const cv::TermCriteria check(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 10, 0.02);
  cv::calcOpticalFlowPyrLK(b, a, *next, back, ok_back, cv::noArray(), Window(), 0, check, cv::OPTFLOW_USE_INITIAL_FLOW);
  std::vector<uint8_t> lost(from.size(), 0);
  for (size_t i = 0; i < from.size(); ++i) {
    const cv::Point2f& p = (*next)[i];
    const bool inside = p.x >= 0 && p.y >= 0 && p.x <= picture.width - 1 && p.y <= picture.height - 1;
    const double fb = std::hypot(back[i].x - from[i].x, back[i].y - from[i].y);
    lost[i] = !ok_fwd[i] || !ok_back[i] || !inside || !(fb <= config_.max_fb_error) || !std::isfinite(p.x) ||
              !std::isfinite(p.y);
  }
  return lost;
}

void TrackerImpl::Settle(const std::vector<uint8_t>& lost, std::vector<cv::Point2f> next, cv::Size picture) {
  repaired_.assign(lost.begin(), lost.end());
  for (cv::Point2f& p : next) {
    p.x = std::clamp(p.x, 0.f, float(picture.width - 1));
    p.y = std::clamp(p.y, 0.f, float(picture.height - 1));
  }
  points_ = std::move(next);
}

// The kNeighbours knots nearest to knot i (distance, index) among those
// not `excluded`, nearest first.
std::vector<std::pair<float, size_t>> TrackerImpl::NearestGood(size_t i, const std::vector<uint8_t>& excluded) const {
  std::vector<std::pair<float, size_t>> near;
  for (size_t j = 0; j < points_.size(); ++j)
    if (!excluded[j]) near.emplace_back(std::hypot(points_[j].x - points_[i].x, points_[j].y - points_[i].y), j);
  const size_t k = std::min<size_t>(kNeighbours, near.size());
  std::partial_sort(near.begin(), near.begin() + k, near.end());
  near.resize(k);
  return near;
}

// Inverse-distance weighted motion of the nearest good neighbours.
void TrackerImpl::RepairNeighbours(const std::vector<uint8_t>& lost, std::vector<cv::Point2f>* next_out) const {
  std::vector<cv::Point2f>& next = *next_out;
  for (size_t i = 0; i < points_.size(); ++i) {
    if (!lost[i]) continue;
    double wsum = 0, dx = 0, dy = 0;
    for (const auto& [distance, j] : NearestGood(i, lost)) {
      const double wgt = 1.0 / (distance + 1.0);
      dx += wgt * (next[j].x - points_[j].x);
      dy += wgt * (next[j].y - points_[j].y);
      wsum += wgt;
    }
    next[i] = points_[i];
    if (wsum > 0) next[i] += cv::Point2f(float(dx / wsum), float(dy / wsum));
  }
}

// The motion field of the good knots: displacement this frame as a smoothing
// thin-plate spline of the position, lambda chosen by closed-form
// leave-one-out; outliers by their leave-one-out residual (the motion the
// others predict for them) against a robust spread; then lost knots and
// outliers move with a field fitted without them, clamped to the range of
// their nearest good neighbours' motion. False when too few knots
// are good for a field (the caller falls back to neighbours).
bool TrackerImpl::RepairRbf(std::vector<uint8_t>* lost_io, std::vector<cv::Point2f>* next_io, int width) {
  std::vector<uint8_t>& lost = *lost_io;
  std::vector<cv::Point2f>& next = *next_io;
  constexpr size_t kMinGood = 8;
  auto fit = [&](const std::vector<uint8_t>& excluded, RbfSamples* samples, std::vector<size_t>* index) {
    samples->dims = 2, samples->outputs = 2;
    for (size_t i = 0; i < points_.size(); ++i) {
      if (excluded[i]) continue;
      samples->x.insert(samples->x.end(), {double(points_[i].x), double(points_[i].y)});
      samples->y.insert(samples->y.end(), {double(next[i].x - points_[i].x), double(next[i].y - points_[i].y)});
      index->push_back(i);
    }
    return index->size() >= kMinGood;
  };
  RbfSamples samples;
  std::vector<size_t> index;
  if (!fit(lost, &samples, &index)) return false;
  RbfSettings settings;  // thin-plate spline, linear term
  std::vector<double> loo;
  if (smoothing_age_ > 0 && smoothing_generation_ == generation_) {
    settings.lambda = smoothing_;
    auto residuals = RbfLeaveOneOutResiduals(samples, settings);
    if (residuals.ok()) loo = std::move(residuals.value());
  }
  if (loo.empty()) {
    auto cv_choice = RbfChooseByCrossValidation(samples, settings, {1e-3, 1e-2, 1e-1, 1.0, 10.0});
    if (!cv_choice.ok()) return false;
    settings = cv_choice->settings;
    loo = std::move(cv_choice->residuals);
    smoothing_ = settings.lambda, smoothing_age_ = kSmoothingRefresh, smoothing_generation_ = generation_;
  }
  --smoothing_age_;
  std::vector<double> residual(index.size());
  for (size_t k = 0; k < index.size(); ++k) residual[k] = std::hypot(loo[2 * k], loo[2 * k + 1]);
  std::vector<double> sorted = residual;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double spread = 1.4826 * sorted[sorted.size() / 2];
  const double limit = std::max(config_.outlier_min_px * width / 240.0, config_.outlier_spread * spread);
  std::vector<uint8_t> excluded = lost;
  bool any = std::count(lost.begin(), lost.end(), 1) > 0;
  for (size_t k = 0; k < index.size(); ++k)
    if (residual[k] > limit) excluded[index[k]] = 1, any = true;
  if (!any) return true;
  RbfSamples kept;
  std::vector<size_t> kept_index;
  if (!fit(excluded, &kept, &kept_index)) return false;
  auto field = RbfModel::Fit(kept, settings);
  if (!field.ok()) return false;
  for (size_t i = 0; i < points_.size(); ++i) {
    if (!excluded[i]) continue;
    const double p[2] = {points_[i].x, points_[i].y};
    double d[2];
    field->Evaluate(p, d);
    // Never beyond what its nearest good neighbours do: across a face's
    // edge the smooth field mixes the face's motion with the background's.
    double lo[2] = {1e9, 1e9}, hi[2] = {-1e9, -1e9};
    for (const auto& near : NearestGood(i, excluded)) {
      const size_t j = near.second;
      const double dj[2] = {next[j].x - points_[j].x, next[j].y - points_[j].y};
      for (int c = 0; c < 2; ++c) lo[c] = std::min(lo[c], dj[c]), hi[c] = std::max(hi[c], dj[c]);
    }
    for (int c = 0; c < 2; ++c) d[c] = std::clamp(d[c], lo[c], hi[c]);
    next[i] = points_[i] + cv::Point2f(float(d[0]), float(d[1]));
  }
  lost = std::move(excluded);
  return true;
}

}  // namespace

Result<std::unique_ptr<Tracker>> Tracker::Create(const TrackerConfig& config) {
  if (config.max_knots < 4 || config.max_knots > kMaxKnots) return InvalidArgument("max_knots must be 4..1024");
  if (config.window < 5 || config.window > 63) return InvalidArgument("window must be 5..63");
  if (config.pyramid_levels < 0 || config.pyramid_levels > 6) return InvalidArgument("pyramid_levels must be 0..6");
  if (!(config.face_share >= 0 && config.face_share <= 1)) return InvalidArgument("face_share must be 0..1");
  if (!(config.outlier_min_px >= 0 && config.outlier_min_px < 1e6) || !(config.outlier_spread > 0 && config.outlier_spread < 1e6))
    return InvalidArgument("outlier_min_px must be >= 0 and outlier_spread > 0");
  // Written so that NaN fails too: a NaN max_fb_error loses every knot, a NaN
  // reseed_fraction never reseeds.
  if (!(config.max_fb_error > 0 && config.max_fb_error < 1e6)) return InvalidArgument("max_fb_error must be > 0");
  if (!(config.reseed_fraction >= 0 && config.reseed_fraction <= 1)) return InvalidArgument("reseed_fraction must be 0..1");
  // goodFeaturesToTrack throws unless its quality is > 0, and the weak pass uses a tenth of it.
  if (!(config.quality_level >= 1e-6 && config.quality_level <= 1)) return InvalidArgument("quality_level must be 1e-6..1");
  if (config.repair != TrackerConfig::Repair::kNeighbours && config.repair != TrackerConfig::Repair::kRbf)
    return InvalidArgument("repair must be kNeighbours or kRbf");
  return std::unique_ptr<Tracker>(new TrackerImpl(config));
}

}  // namespace knotcast
