// Radial basis function and Hyper Basis Function networks (the paper's
// Appendix 1, eq. 6-9, and §4.1): learn a vector-valued map R^d -> R^m from
// N examples,
//
//   f(x) = sum_i c_i G(|x - t_i|^2) + p(x),   p of degree none, 0 or 1.
//
// RbfModel puts a centre on every example and solves for the coefficients
// (exact interpolation at lambda = 0, smoothing above). HyperBfModel has
// n < N movable centres and a learned metric |W (x - t)|^2, trained by
// steepest descent or by the paper's random changes.
//
// Inputs are centred and scaled to unit RMS radius before anything is solved
// (one scale for all dimensions, so radial stays radial); shape parameters
// are in those scaled units, so one value suits pixels and radians alike.
#ifndef KNOTCAST_RBF_H_
#define KNOTCAST_RBF_H_

#include <cstddef>
#include <cstdint>
#include <vector>

#include "knotcast/status.h"

namespace knotcast {

enum class RbfKernel {
  kGaussian,             // exp(-(e r)^2)
  kMultiquadric,         // sqrt(1 + (e r)^2)
  kInverseMultiquadric,  // 1 / sqrt(1 + (e r)^2)
  kThinPlateSpline,      // r^2 log r (no shape parameter)
  kPolyharmonic3,        // r^3 (no shape parameter)
};

enum class RbfPolynomial { kNone, kConstant, kLinear };

// Whether `kernel` reads a shape parameter e.
bool RbfKernelHasShape(RbfKernel kernel);
// G at squared distance s >= 0 with shape e.
double RbfKernelValue(RbfKernel kernel, double shape, double s);

// N examples: x holds N rows of `dims` values, y N rows of `outputs` values.
struct RbfSamples {
  int dims = 0;
  int outputs = 0;
  std::vector<double> x;
  std::vector<double> y;

  size_t count() const { return dims > 0 ? x.size() / size_t(dims) : 0; }
  Status Check() const;  // sizes agree, values finite, at least one example
};

struct RbfSettings {
  RbfKernel kernel = RbfKernel::kThinPlateSpline;
  double shape = 1.0;                                 // e, scaled units; kernels with a shape only
  RbfPolynomial polynomial = RbfPolynomial::kLinear;  // TPS and r^3 need at least kLinear in 2-D to be
                                                      // well posed; kGaussian and inverse MQ need none
  double lambda = 0.0;                                // regularisation: G + lambda I; 0 interpolates
  bool scale_inputs = true;                           // centre and scale the inputs (off: use them as given)
};

// Hard limits on what Fit() takes: the dense solve is O(N^3).
constexpr size_t kMaxRbfExamples = 8000;
constexpr int kMaxRbfDims = 2048;  // a knot configuration has 2 per knot
constexpr int kMaxRbfOutputs = 4096;

class RbfModel {
 public:
  RbfModel() = default;

  // Solves the saddle-point system [G + lambda I, P; P^T, 0] [c; a] = [y; 0].
  // Fails with kInvalidArgument on bad sizes or settings, and on a singular
  // or numerically singular system (duplicate centres at lambda = 0, fewer
  // distinct examples than polynomial terms, a Gaussian too flat to solve).
  static Result<RbfModel> Fit(const RbfSamples& samples, const RbfSettings& settings);

  int dims() const { return dims_; }
  int outputs() const { return outputs_; }
  size_t centre_count() const { return centres_.size() / size_t(dims_ ? dims_ : 1); }
  const RbfSettings& settings() const { return settings_; }

  // f(x): `x` has dims() values, `out` receives outputs() values.
  void Evaluate(const double* x, double* out) const;
  // f at each row of `points` (count x dims), outputs interleaved.
  std::vector<double> Evaluate(const std::vector<double>& points) const;

  // The model in the scaled frame, for fast evaluators: x_scaled = (x - offset) * scale.
  const std::vector<double>& offset() const { return offset_; }
  double scale() const { return scale_; }
  const std::vector<double>& scaled_centres() const { return centres_; }  // N x dims
  const std::vector<double>& weights() const { return weights_; }         // N x outputs
  // Polynomial coefficients in the scaled frame: row 0 the constant, then one
  // row per dimension (kLinear); outputs values per row.
  const std::vector<double>& polynomial() const { return poly_; }

 private:
  RbfSettings settings_;
  int dims_ = 0, outputs_ = 0;
  std::vector<double> offset_;
  double scale_ = 1.0;
  std::vector<double> centres_, weights_, poly_;
};

// Leave-one-out residuals y_i - f_{-i}(x_i) (N x outputs), where f_{-i} is
// fitted to all examples but i with the same settings, in closed form
// (Rippa 1999): e_i = c_i / (M^-1)_ii, one factorisation instead of N refits.
Result<std::vector<double>> RbfLeaveOneOutResiduals(const RbfSamples& samples, const RbfSettings& settings);

struct RbfCrossValidation {
  RbfSettings settings;  // the candidate with the least leave-one-out error
  double loo_rms = 0;    // its RMS leave-one-out residual over all outputs
  std::vector<double> residuals;  // its leave-one-out residuals, as RbfLeaveOneOutResiduals gives them
};

// Picks lambda (and the shape, for kernels with one) by closed-form
// leave-one-out cross-validation over the candidate lists; an empty list
// means the default ladder (lambda 0 and 1e-10 .. 1e2 by decades; shape
// 0.25 .. 16 by factors of 2). One eigendecomposition per shape serves every
// lambda. Candidates that are singular are skipped.
Result<RbfCrossValidation> RbfChooseByCrossValidation(const RbfSamples& samples, const RbfSettings& base,
                                                      std::vector<double> lambdas = {},
                                                      std::vector<double> shapes = {});

// A 2-D model's values on every pixel of a width x height grid (pixel (x, y)
// at input (x, y)), outputs interleaved per pixel, row-major.
struct RbfGrid {
  int width = 0, height = 0, outputs = 0;
  std::vector<float> values;
  // Guaranteed bound on |value - f(x, y)| over the grid, from the kernel's
  // derivatives on each lattice cell (0 for the exact evaluation, apart from
  // float rounding).
  double error_bound = 0;
};

// At most this many values (width x height x outputs): 1 GiB of floats, a
// 16384 x 16384 grid of one output or 8192 x 8192 of four.
constexpr size_t kMaxRbfGridValues = size_t(1) << 28;

// lattice_step 1: f exactly at every pixel. lattice_step s > 1: f exactly on
// the pixels whose x and y are multiples of s (and on the last row and
// column), bilinear in between, with the bound of that interpolation. Fails
// (kInvalidArgument) on a model without two inputs, a width or height outside
// 1..16384, a step outside 1..1024, or more than kMaxRbfGridValues values.
Result<RbfGrid> EvaluateOnGrid(const RbfModel& model, int width, int height, int lattice_step);

// ---------------------------------------------------------------------------
// Hyper Basis Functions.

enum class HyperBfMetric { kFixed, kDiagonal, kFull };  // W held, diagonal, or a full d x d matrix
enum class HyperBfMethod { kSteepestDescent, kRandomChange };

struct HyperBfSettings {
  int centres = 8;                                      // n < N
  RbfKernel kernel = RbfKernel::kGaussian;
  double shape = 1.0;                                   // initial W = shape * I
  RbfPolynomial polynomial = RbfPolynomial::kConstant;
  HyperBfMetric metric = HyperBfMetric::kDiagonal;
  bool move_centres = true;
  int iterations = 400;
  // Steepest descent: first step length, grown by 10 % after a step that
  // lowers the error and halved (step undone) after one that does not.
  double step = 0.05;
  // Random change: each change moves centres and W by Gaussian noise of this
  // size (scaled units) and re-solves the coefficients; a change that raises
  // the error by dE is kept with probability exp(-dE / T), T falling
  // linearly from temperature * E0 to 0.
  double change_size = 0.05;
  double temperature = 0.01;
  uint64_t seed = 1;
  double ridge = 1e-9;  // least-squares regularisation of the coefficients, relative
};

struct HyperBfTrace {
  std::vector<double> error;  // the error functional after each iteration (mean squared residual)
  int accepted_rises = 0;     // random change: changes kept although the error rose
};

class HyperBfModel {
 public:
  HyperBfModel() = default;

  // Initial centres: a seeded farthest-point subset of the examples;
  // coefficients by least squares; then `method` for settings.iterations.
  static Result<HyperBfModel> Train(const RbfSamples& samples, const HyperBfSettings& settings,
                                    HyperBfMethod method, HyperBfTrace* trace = nullptr);
  // The plain network the training starts from: the same centres and W, only
  // the coefficients solved. What HyperBF is measured against.
  static Result<HyperBfModel> Initial(const RbfSamples& samples, const HyperBfSettings& settings);

  int dims() const { return dims_; }
  int outputs() const { return outputs_; }
  void Evaluate(const double* x, double* out) const;
  // Mean over the examples of |y - f(x)|^2.
  double MeanSquaredError(const RbfSamples& samples) const;

  // Parameters, scaled frame: centres n x d, metric d x d (row-major), coefficients n x m.
  const std::vector<double>& centres() const { return centres_; }
  const std::vector<double>& metric() const { return metric_; }
  const std::vector<double>& coefficients() const { return coef_; }

  // For tests: the error functional and its analytic gradient over every
  // trained parameter, in the order coefficients, polynomial, centres, metric.
  std::vector<double> Parameters() const;
  void SetParameters(const std::vector<double>& p);
  double ErrorAndGradient(const RbfSamples& samples, std::vector<double>* gradient) const;

 private:
  friend class HyperBfTrainer;
  HyperBfSettings settings_;
  int dims_ = 0, outputs_ = 0;
  std::vector<double> offset_;
  double scale_ = 1.0;
  std::vector<double> centres_, metric_, coef_, poly_;
};

}  // namespace knotcast

#endif  // KNOTCAST_RBF_H_
