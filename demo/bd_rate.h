// Bjøntegaard-delta figures between rate-quality curves (VCEG-M33, with the
// piecewise cubic Hermite interpolation of the JCT-VC common test conditions):
// log10(rate) as a shape-preserving cubic of quality, integrated over the
// quality range both curves cover.
#ifndef KNOTCAST_DEMO_BD_RATE_H_
#define KNOTCAST_DEMO_BD_RATE_H_

#include <vector>

#include "knotcast/status.h"

namespace knotcast::demo {

struct RdPoint {
  double rate = 0;     // kbit/s, > 0
  double quality = 0;  // SSIM or PSNR dB: higher is better
};

// The points no other point beats (one with at most its rate and at least
// its quality, better in one), by rising rate. A BD figure needs quality to
// rise with rate; points past a codec's saturation are dropped by this.
std::vector<RdPoint> ParetoFront(std::vector<RdPoint> points);

// The piecewise cubic Hermite interpolant of (x, y), x strictly rising, with
// Fritsch-Carlson slopes (monotone data stay monotone) and the
// three-point end slopes of MATLAB's pchip; linear for two points.
class Pchip {
 public:
  static Result<Pchip> Fit(const std::vector<double>& x, const std::vector<double>& y);
  double operator()(double x) const;  // clamped into [x.front(), x.back()]
  double Integral(double a, double b) const;  // of the interpolant, a <= b within the range
  double lo() const { return x_.front(); }
  double hi() const { return x_.back(); }

 private:
  std::vector<double> x_, y_, d_;
};

// Bjøntegaard-delta rate of `test` against `anchor`, percent: the mean
// change in bitrate at equal quality (negative: test needs fewer bits).
// Each curve needs at least two points on its Pareto front and the
// curves' quality ranges must overlap.
Result<double> BdRate(const std::vector<RdPoint>& anchor, const std::vector<RdPoint>& test);

// Bjøntegaard-delta quality of `test` against `anchor`: the mean change in
// quality at equal rate, over the log-rate range both cover.
Result<double> BdQuality(const std::vector<RdPoint>& anchor, const std::vector<RdPoint>& test);

// The rate `curve` needs for `quality`, log-rate interpolated along its
// Pareto front; an error outside the range it covers.
Result<double> RateAtQuality(const std::vector<RdPoint>& curve, double quality);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_BD_RATE_H_
