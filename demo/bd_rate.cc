#include "bd_rate.h"

#include <algorithm>
#include <cmath>

namespace knotcast::demo {
namespace {

// MATLAB's pchip end slope: the three-point estimate, kept to the data's shape.
double EndSlope(double h1, double h2, double del1, double del2) {
  double d = ((2 * h1 + h2) * del1 - h1 * del2) / (h1 + h2);
  if (d * del1 <= 0) return 0;
  if (del1 * del2 < 0 && std::abs(d) > std::abs(3 * del1)) d = 3 * del1;
  return d;
}

// The integral over [0, t] of the Hermite basis on a unit interval.
void BasisIntegrals(double t, double out[4]) {
  const double t2 = t * t, t3 = t2 * t, t4 = t3 * t;
  out[0] = t4 / 2 - t3 + t;                 // h00 = 2t^3 - 3t^2 + 1
  out[1] = t4 / 4 - 2 * t3 / 3 + t2 / 2;    // h10 = t^3 - 2t^2 + t
  out[2] = -t4 / 2 + t3;                    // h01 = -2t^3 + 3t^2
  out[3] = t4 / 4 - t3 / 3;                 // h11 = t^3 - t^2
}

bool Finite(const std::vector<RdPoint>& c) {
  for (const RdPoint& p : c)
    if (!std::isfinite(p.rate) || !std::isfinite(p.quality) || !(p.rate > 0)) return false;
  return true;
}

// log10(rate) as a function of quality (or quality of log10(rate) when
// `of_rate`), along the curve's Pareto front.
Result<Pchip> CurveOf(const std::vector<RdPoint>& curve, bool of_rate) {
  if (!Finite(curve)) return InvalidArgument("bd: every rate must be finite and > 0, every quality finite");
  const std::vector<RdPoint> front = ParetoFront(curve);
  if (front.size() < 2) return InvalidArgument("bd: a curve needs two points where quality rises with rate");
  std::vector<double> x, y;
  for (const RdPoint& p : front) {
    x.push_back(of_rate ? std::log10(p.rate) : p.quality);
    y.push_back(of_rate ? p.quality : std::log10(p.rate));
  }
  return Pchip::Fit(x, y);
}

// The mean difference test - anchor over the range both cover.
Result<double> MeanGap(const Pchip& anchor, const Pchip& test) {
  const double lo = std::max(anchor.lo(), test.lo()), hi = std::min(anchor.hi(), test.hi());
  if (!(hi > lo)) return InvalidArgument("bd: the curves do not overlap");
  return (test.Integral(lo, hi) - anchor.Integral(lo, hi)) / (hi - lo);
}

}  // namespace

std::vector<RdPoint> ParetoFront(std::vector<RdPoint> points) {
  // By rising rate (equal rates: best quality first); a point stays when its
  // quality is above every cheaper one's.
  std::sort(points.begin(), points.end(), [](const RdPoint& a, const RdPoint& b) {
    return a.rate != b.rate ? a.rate < b.rate : a.quality > b.quality;
  });
  std::vector<RdPoint> front;
  for (const RdPoint& p : points)
    if (front.empty() || p.quality > front.back().quality) {
      if (!front.empty() && p.rate == front.back().rate) continue;
      front.push_back(p);
    }
  return front;
}

Result<Pchip> Pchip::Fit(const std::vector<double>& x, const std::vector<double>& y) {
  const size_t n = x.size();
  if (n < 2 || y.size() != n) return InvalidArgument("pchip: needs two or more points, as many x as y");
  for (size_t i = 0; i < n; ++i) {
    if (!std::isfinite(x[i]) || !std::isfinite(y[i])) return InvalidArgument("pchip: points must be finite");
    if (i > 0 && !(x[i] > x[i - 1])) return InvalidArgument("pchip: x must rise strictly");
  }
  Pchip p;
  p.x_ = x, p.y_ = y, p.d_.assign(n, 0.0);
  std::vector<double> h(n - 1), del(n - 1);
  for (size_t i = 0; i + 1 < n; ++i) h[i] = x[i + 1] - x[i], del[i] = (y[i + 1] - y[i]) / h[i];
  if (n == 2) {
    p.d_[0] = p.d_[1] = del[0];
    return p;
  }
  for (size_t k = 1; k + 1 < n; ++k) {
    if (del[k - 1] * del[k] <= 0) continue;  // a peak or a flat: slope 0 keeps the shape
    const double w1 = 2 * h[k] + h[k - 1], w2 = h[k] + 2 * h[k - 1];
    p.d_[k] = (w1 + w2) / (w1 / del[k - 1] + w2 / del[k]);
  }
  p.d_[0] = EndSlope(h[0], h[1], del[0], del[1]);
  p.d_[n - 1] = EndSlope(h[n - 2], h[n - 3], del[n - 2], del[n - 3]);
  return p;
}

double Pchip::operator()(double v) const {
  v = std::clamp(v, x_.front(), x_.back());
  const size_t k = std::min<size_t>(x_.size() - 2, size_t(std::upper_bound(x_.begin(), x_.end(), v) - x_.begin()) - 1);
  const double h = x_[k + 1] - x_[k], t = (v - x_[k]) / h;
  const double t2 = t * t, t3 = t2 * t;
  return (2 * t3 - 3 * t2 + 1) * y_[k] + (t3 - 2 * t2 + t) * h * d_[k] + (-2 * t3 + 3 * t2) * y_[k + 1] +
         (t3 - t2) * h * d_[k + 1];
}

double Pchip::Integral(double a, double b) const {
  a = std::clamp(a, x_.front(), x_.back()), b = std::clamp(b, x_.front(), x_.back());
  if (!(b > a)) return 0;
  double sum = 0;
  for (size_t k = 0; k + 1 < x_.size(); ++k) {
    const double lo = std::max(a, x_[k]), hi = std::min(b, x_[k + 1]);
    if (!(hi > lo)) continue;
    const double h = x_[k + 1] - x_[k];
    double i0[4], i1[4];
    BasisIntegrals((lo - x_[k]) / h, i0);
    BasisIntegrals((hi - x_[k]) / h, i1);
    const double c[4] = {y_[k], h * d_[k], y_[k + 1], h * d_[k + 1]};
    for (int j = 0; j < 4; ++j) sum += c[j] * (i1[j] - i0[j]) * h;
  }
  return sum;
}

Result<double> BdRate(const std::vector<RdPoint>& anchor, const std::vector<RdPoint>& test) {
  auto a = CurveOf(anchor, false);
  if (!a.ok()) return a.status();
  auto t = CurveOf(test, false);
  if (!t.ok()) return t.status();
  auto gap = MeanGap(a.value(), t.value());
  if (!gap.ok()) return gap.status();
  return (std::pow(10.0, gap.value()) - 1.0) * 100.0;
}

Result<double> BdQuality(const std::vector<RdPoint>& anchor, const std::vector<RdPoint>& test) {
  auto a = CurveOf(anchor, true);
  if (!a.ok()) return a.status();
  auto t = CurveOf(test, true);
  if (!t.ok()) return t.status();
  return MeanGap(a.value(), t.value());
}

Result<double> RateAtQuality(const std::vector<RdPoint>& curve, double quality) {
  auto c = CurveOf(curve, false);
  if (!c.ok()) return c.status();
  if (!(quality >= c->lo() && quality <= c->hi())) return InvalidArgument("bd: quality outside the curve's range");
  return std::pow(10.0, c.value()(quality));
}

}  // namespace knotcast::demo
