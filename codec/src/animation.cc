#include "knotcast/animation.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "mesh.h"
#include "warp.h"

namespace knotcast {
namespace {

// Fixed knots on the picture's rim: the corners of the hull the mesh needs
// first, in Triangulate's order, then the edge midpoints.
std::vector<Knot> RimKnots(int width, int height) {
  const float l = -0.5f, t = -0.5f, r = width - 0.5f, b = height - 0.5f;
  const float cx = (width - 1) * 0.5f, cy = (height - 1) * 0.5f;
  return {{l, t}, {r, t}, {r, b}, {l, b}, {cx, t}, {r, cy}, {cx, b}, {l, cy}};
}

// Mesh topology from the view's knots: 1/16 pixel integers inside the hull
// (a knot outside the picture is clamped onto its rim for the topology only).
std::vector<Triangle> MeshOf(const std::vector<Knot>& knots, int width, int height) {
  const int64_t w16 = int64_t(width) * 16, h16 = int64_t(height) * 16;
  std::vector<IntPoint> points;
  points.reserve(knots.size());
  for (const Knot& k : knots) {
    const int64_t x = std::llround((double(k.x) + 0.5) * 16.0), y = std::llround((double(k.y) + 0.5) * 16.0);
    points.push_back({int32_t(std::clamp<int64_t>(x, 0, w16)), int32_t(std::clamp<int64_t>(y, 0, h16))});
  }
  return Triangulate(points);
}

bool AllFinite(const std::vector<Knot>& knots) {
  for (const Knot& k : knots)
    if (!std::isfinite(k.x) || !std::isfinite(k.y) || std::abs(k.x) > 1e6f || std::abs(k.y) > 1e6f) return false;
  return true;
}

Status CheckView(const KnotView& view) {
  if (view.image.width < 2 || view.image.height < 2 || view.image.width > 16384 || view.image.height > 16384)
    return InvalidArgument("animation: picture size out of range");
  if (view.image.pixels.size() != size_t(view.image.width) * view.image.height * 3)
    return InvalidArgument("animation: picture has the wrong number of bytes");
  if (view.knots.size() > kMaxAnimationKnots)
    return InvalidArgument("animation: more than " + std::to_string(kMaxAnimationKnots) + " knots");
  if (!AllFinite(view.knots)) return InvalidArgument("animation: a knot is not finite or far outside the picture");
  return Status::Ok();
}

double RmsRadius(const std::vector<Knot>& centred) {
  double s = 0;
  for (const Knot& k : centred) s += double(k.x) * k.x + double(k.y) * k.y;
  return std::sqrt(s / double(centred.size()));
}

}  // namespace

std::vector<Knot> BarycentricKnots(const std::vector<Knot>& knots, Knot* barycentre) {
  double sx = 0, sy = 0;
  for (const Knot& k : knots) sx += k.x, sy += k.y;
  const double n = knots.empty() ? 1.0 : double(knots.size());
  const Knot c{float(sx / n), float(sy / n)};
  std::vector<Knot> out;
  out.reserve(knots.size());
  for (const Knot& k : knots) out.push_back({k.x - c.x, k.y - c.y});
  if (barycentre) *barycentre = c;
  return out;
}

// ---------------------------------------------------------------------------

Status KnotExamples::Check() const {
  if (dims < 1 || dims > kMaxAnimationParams) return InvalidArgument("animation: parameter count out of range");
  if (knots.empty()) return InvalidArgument("animation: no examples");
  if (knots.size() > kMaxAnimationExamples)
    return InvalidArgument("animation: more than " + std::to_string(kMaxAnimationExamples) + " examples");
  if (params.size() != knots.size() * size_t(dims))
    return InvalidArgument("animation: examples and parameters do not match");
  const size_t n = knots.front().size();
  if (n < 1 || n > kMaxAnimationKnots) return InvalidArgument("animation: knot count out of range");
  for (const auto& k : knots) {
    if (k.size() != n) return InvalidArgument("animation: examples have different knot counts");
    if (!AllFinite(k)) return InvalidArgument("animation: a knot is not finite");
  }
  for (double p : params)
    if (!std::isfinite(p)) return InvalidArgument("animation: a parameter is not finite");
  return Status::Ok();
}

Result<KnotMap> KnotMap::Learn(const KnotExamples& examples, const KnotMapSettings& settings) {
  KNOTCAST_RETURN_IF_ERROR(examples.Check());
  RbfSamples samples;
  samples.dims = examples.dims;
  samples.outputs = int(examples.knots.front().size() * 2);
  KnotMap map;
  map.dims_ = examples.dims;
  map.knots_ = examples.knots.front().size();
  map.param_offset_.assign(size_t(examples.dims), 0.0);
  map.param_scale_.assign(size_t(examples.dims), 1.0);
  const size_t count = examples.count();
  if (settings.normalise_params && count > 1) {
    for (int d = 0; d < examples.dims; ++d) {
      double mean = 0, var = 0;
      for (size_t i = 0; i < count; ++i) mean += examples.params[i * examples.dims + d];
      mean /= double(count);
      for (size_t i = 0; i < count; ++i) var += std::pow(examples.params[i * examples.dims + d] - mean, 2);
      const double sd = std::sqrt(var / double(count));
      map.param_offset_[d] = mean;
      if (sd > 0) map.param_scale_[d] = 1.0 / sd;
    }
  }
  samples.x.resize(examples.params.size());
  for (size_t i = 0; i < samples.x.size(); ++i) {
    const size_t d = i % size_t(examples.dims);
    samples.x[i] = (examples.params[i] - map.param_offset_[d]) * map.param_scale_[d];
  }
  samples.y.reserve(examples.count() * size_t(samples.outputs));
  for (const auto& ks : examples.knots)
    for (const Knot& k : ks) samples.y.push_back(k.x), samples.y.push_back(k.y);

  if (settings.network == KnotNetwork::kRbf) {
    RbfSettings rs;
    rs.kernel = settings.kernel;
    rs.shape = settings.shape;
    rs.polynomial = settings.polynomial;
    if (settings.cross_validate) {
      auto cv = RbfChooseByCrossValidation(samples, rs);
      if (!cv.ok()) return cv.status();
      rs = cv->settings;
    }
    auto model = RbfModel::Fit(samples, rs);
    if (!model.ok()) return model.status();
    map.rbf_ = std::make_shared<const RbfModel>(std::move(model).value());
  } else {
    HyperBfSettings hs;
    hs.kernel = settings.kernel;
    hs.shape = settings.shape;
    hs.polynomial = settings.polynomial;
    hs.metric = HyperBfMetric::kDiagonal;
    const int n = int(examples.count());
    hs.centres = settings.hyperbf_centres > 0 ? settings.hyperbf_centres : std::max(1, n - 1);
    if (hs.centres > n) return InvalidArgument("animation: more HyperBF centres than examples");
    hs.iterations = settings.hyperbf_iterations;
    auto model = HyperBfModel::Train(samples, hs, HyperBfMethod::kSteepestDescent);
    if (!model.ok()) return model.status();
    map.hyperbf_ = std::make_shared<const HyperBfModel>(std::move(model).value());
  }
  return map;
}

std::vector<Knot> KnotMap::Evaluate(const double* params) const {
  std::vector<double> x(static_cast<size_t>(dims_)), out(knots_ * 2);
  for (int d = 0; d < dims_; ++d) x[d] = (params[d] - param_offset_[d]) * param_scale_[d];
  if (rbf_) rbf_->Evaluate(x.data(), out.data());
  else if (hyperbf_) hyperbf_->Evaluate(x.data(), out.data());
  std::vector<Knot> k(knots_);
  for (size_t i = 0; i < knots_; ++i) k[i] = {float(out[2 * i]), float(out[2 * i + 1])};
  return k;
}

// ---------------------------------------------------------------------------

Result<Image> WarpView(const KnotView& view, const std::vector<Knot>& knots, WarpMethod method) {
  KNOTCAST_RETURN_IF_ERROR(CheckView(view));
  if (knots.size() != view.knots.size()) return InvalidArgument("animation: knot count differs from the view's");
  if (!AllFinite(knots)) return InvalidArgument("animation: a knot is not finite or far outside the picture");
  const int w = view.image.width, h = view.image.height;
  std::vector<Knot> src = RimKnots(w, h), dst = src;
  src.insert(src.end(), view.knots.begin(), view.knots.end());
  dst.insert(dst.end(), knots.begin(), knots.end());
  Image out = view.image;  // a fold leaves the view showing, never garbage
  if (method == WarpMethod::kMesh) {
    WarpMesh(view.image, src, dst, MeshOf(src, w, h), &out);
  } else if (!WarpTps(view.image, src, dst, &out)) {
    return InvalidArgument("animation: no thin-plate spline through these knots");
  }
  return out;
}

double FoldedTriangleShare(const KnotView& view, const std::vector<Knot>& knots) {
  if (!CheckView(view).ok() || knots.size() != view.knots.size() || !AllFinite(knots)) return 1.0;
  const int w = view.image.width, h = view.image.height;
  std::vector<Knot> src = RimKnots(w, h), dst = src;
  src.insert(src.end(), view.knots.begin(), view.knots.end());
  dst.insert(dst.end(), knots.begin(), knots.end());
  const std::vector<Triangle> tris = MeshOf(src, w, h);
  if (tris.empty()) return 0.0;
  auto orient = [](const std::vector<Knot>& k, const Triangle& t) {
    return (double(k[t.b].x) - k[t.a].x) * (double(k[t.c].y) - k[t.a].y) -
           (double(k[t.b].y) - k[t.a].y) * (double(k[t.c].x) - k[t.a].x);
  };
  size_t folded = 0;
  for (const Triangle& t : tris)
    if (orient(src, t) * orient(dst, t) <= 0) ++folded;
  return double(folded) / double(tris.size());
}

Result<Image> BlendViews(const std::vector<const KnotView*>& views, const std::vector<double>& weights,
                         const std::vector<Knot>& knots, WarpMethod method) {
  if (views.empty() || views.size() != weights.size()) return InvalidArgument("animation: one weight per view");
  double total = 0;
  for (double w : weights) {
    if (!(w >= 0) || !std::isfinite(w)) return InvalidArgument("animation: weights must be finite and >= 0");
    total += w;
  }
  if (!(total > 0)) return InvalidArgument("animation: the weights are all 0");
  // Every view, weighted or not, is checked before the buffer is sized from the first.
  for (const KnotView* view : views) {
    if (!view) return InvalidArgument("animation: a view is null");
    KNOTCAST_RETURN_IF_ERROR(CheckView(*view));
    if (view->image.width != views.front()->image.width || view->image.height != views.front()->image.height)
      return InvalidArgument("animation: views of different sizes");
  }
  const int w = views.front()->image.width, h = views.front()->image.height;
  std::vector<float> acc(size_t(w) * h * 3, 0.f);
  for (size_t v = 0; v < views.size(); ++v) {
    if (weights[v] == 0) continue;
    auto warped = WarpView(*views[v], knots, method);
    if (!warped.ok()) return warped.status();
    const float wv = float(weights[v] / total);
    const std::vector<uint8_t>& px = warped->pixels;
    for (size_t i = 0; i < acc.size(); ++i) acc[i] += wv * px[i];
  }
  Image out(w, h);
  for (size_t i = 0; i < acc.size(); ++i) out.pixels[i] = uint8_t(std::clamp(std::lround(acc[i]), 0l, 255l));
  return out;
}

// ---------------------------------------------------------------------------

Result<Inbetweener> Inbetweener::Create(std::vector<InbetweenKey> keys, const KnotMapSettings& settings,
                                        WarpMethod method) {
  if (keys.size() < 2) return InvalidArgument("animation: in-betweening needs at least two keys");
  if (keys.size() > kMaxAnimationExamples) return InvalidArgument("animation: too many keys");
  for (const auto& k : keys) {
    KNOTCAST_RETURN_IF_ERROR(CheckView(k.view));
    if (!std::isfinite(k.time)) return InvalidArgument("animation: a key's time is not finite");
    if (k.view.image.width != keys[0].view.image.width || k.view.image.height != keys[0].view.image.height)
      return InvalidArgument("animation: keys of different picture sizes");
    if (k.view.knots.size() != keys[0].view.knots.size())
      return InvalidArgument("animation: keys with different knot counts");
  }
  std::stable_sort(keys.begin(), keys.end(), [](const auto& a, const auto& b) { return a.time < b.time; });
  for (size_t i = 1; i < keys.size(); ++i)
    if (!(keys[i].time > keys[i - 1].time)) return InvalidArgument("animation: two keys at the same time");
  KnotExamples ex;
  ex.dims = 1;
  for (const auto& k : keys) ex.params.push_back(k.time), ex.knots.push_back(k.view.knots);
  auto map = KnotMap::Learn(ex, settings);
  if (!map.ok()) return map.status();
  Inbetweener in;
  in.keys_ = std::move(keys);
  in.map_ = std::move(map).value();
  in.method_ = method;
  return in;
}

std::vector<Knot> Inbetweener::KnotsAt(double time) const { return map_.Evaluate(&time); }

Result<Image> Inbetweener::FrameAt(double time) const {
  if (!std::isfinite(time)) return InvalidArgument("animation: time is not finite");
  const std::vector<Knot> knots = KnotsAt(time);
  if (time <= keys_.front().time) return WarpView(keys_.front().view, knots, method_);
  if (time >= keys_.back().time) return WarpView(keys_.back().view, knots, method_);
  size_t i = 0;
  while (keys_[i + 1].time <= time) ++i;
  const double a = (time - keys_[i].time) / (keys_[i + 1].time - keys_[i].time);
  return BlendViews({&keys_[i].view, &keys_[i + 1].view}, {1.0 - a, a}, knots, method_);
}

// ---------------------------------------------------------------------------

Result<ParallelDeformation> ParallelDeformation::Create(const std::vector<Knot>& prototype_reference,
                                                        const std::vector<Knot>& target_reference,
                                                        DeformationMode mode) {
  if (prototype_reference.size() < 2 || prototype_reference.size() > kMaxAnimationKnots)
    return InvalidArgument("animation: knot count out of range");
  if (target_reference.size() != prototype_reference.size())
    return InvalidArgument("animation: the target has " + std::to_string(target_reference.size()) +
                           " knots, the prototype " + std::to_string(prototype_reference.size()));
  if (!AllFinite(prototype_reference) || !AllFinite(target_reference))
    return InvalidArgument("animation: a knot is not finite");
  ParallelDeformation d;
  d.mode_ = mode;
  d.proto_ = BarycentricKnots(prototype_reference, &d.proto_centre_);
  d.target_ = BarycentricKnots(target_reference, &d.target_centre_);
  d.proto_radius_ = RmsRadius(d.proto_);
  const double target_radius = RmsRadius(d.target_);
  if (!(d.proto_radius_ > 1e-6) || !(target_radius > 1e-6))
    return InvalidArgument("animation: the reference knots are all in one place");
  d.rho_ = target_radius / d.proto_radius_;
  return d;
}

Result<std::vector<Knot>> ParallelDeformation::Apply(const std::vector<Knot>& prototype_now) const {
  if (prototype_now.size() != proto_.size()) return InvalidArgument("animation: the prototype's knot count changed");
  if (!AllFinite(prototype_now)) return InvalidArgument("animation: a knot is not finite");
  Knot centre;
  const std::vector<Knot> now = BarycentricKnots(prototype_now, &centre);
  const bool modulated = mode_ == DeformationMode::kScaleModulated;
  const double sigma = modulated ? RmsRadius(now) / proto_radius_ : 1.0;
  const double rho = modulated ? rho_ : 1.0;
  const double bx = double(target_centre_.x) + rho * (double(centre.x) - proto_centre_.x);
  const double by = double(target_centre_.y) + rho * (double(centre.y) - proto_centre_.y);
  std::vector<Knot> out(now.size());
  for (size_t i = 0; i < now.size(); ++i) {
    const double x = sigma * target_[i].x + rho * (double(now[i].x) - sigma * proto_[i].x);
    const double y = sigma * target_[i].y + rho * (double(now[i].y) - sigma * proto_[i].y);
    out[i] = {float(x + bx), float(y + by)};
  }
  return out;
}

Result<std::vector<Knot>> SmoothDisplacements(const std::vector<Knot>& reference, const std::vector<Knot>& moved,
                                              double lambda) {
  if (reference.size() != moved.size() || reference.size() > kMaxAnimationKnots)
    return InvalidArgument("animation: reference and moved knots differ in count");
  if (!(lambda >= 0) || !std::isfinite(lambda)) return InvalidArgument("animation: smoothing must be finite and >= 0");
  if (lambda == 0 || reference.size() < 4) return moved;
  RbfSamples s;
  s.dims = 2, s.outputs = 2;
  for (size_t i = 0; i < reference.size(); ++i) {
    s.x.push_back(reference[i].x), s.x.push_back(reference[i].y);
    s.y.push_back(double(moved[i].x) - reference[i].x), s.y.push_back(double(moved[i].y) - reference[i].y);
  }
  RbfSettings rs;
  rs.kernel = RbfKernel::kThinPlateSpline;
  rs.polynomial = RbfPolynomial::kLinear;
  rs.lambda = lambda;
  auto model = RbfModel::Fit(s, rs);
  if (!model.ok()) return model.status();
  std::vector<Knot> out(reference.size());
  for (size_t i = 0; i < reference.size(); ++i) {
    double d[2];
    model->Evaluate(&s.x[2 * i], d);
    out[i] = {float(reference[i].x + d[0]), float(reference[i].y + d[1])};
  }
  return out;
}

}  // namespace knotcast
