#include "knotcast/rbf.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>

#include <Eigen/Dense>

namespace knotcast {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

// Below this reciprocal condition number a solve is refused: the answer
// would be noise (a flat Gaussian, near-duplicate centres).
constexpr double kMinRcond = 1e-14;

int PolynomialTerms(RbfPolynomial p, int dims) {
  switch (p) {
    case RbfPolynomial::kNone: return 0;
    case RbfPolynomial::kConstant: return 1;
    case RbfPolynomial::kLinear: return 1 + dims;
  }
  return 0;
}

// dG/ds at squared distance s.
double KernelSlope(RbfKernel kernel, double shape, double s) {
  const double e2 = shape * shape;
  switch (kernel) {
    case RbfKernel::kGaussian: return -e2 * std::exp(-e2 * s);
    case RbfKernel::kMultiquadric: return 0.5 * e2 / std::sqrt(1.0 + e2 * s);
    case RbfKernel::kInverseMultiquadric: return -0.5 * e2 / ((1.0 + e2 * s) * std::sqrt(1.0 + e2 * s));
    case RbfKernel::kThinPlateSpline: return s > 0 ? 0.5 * (std::log(s) + 1.0) : 0.0;  // z G'(s) -> 0 at the centre
    case RbfKernel::kPolyharmonic3: return 1.5 * std::sqrt(s);
  }
  return 0;
}

double SquaredDistance(const double* a, const double* b, int d) {
  double s = 0;
  for (int k = 0; k < d; ++k) s += (a[k] - b[k]) * (a[k] - b[k]);
  return s;
}

Status CheckSettings(const RbfSettings& s) {
  if (!(s.lambda >= 0) || !std::isfinite(s.lambda)) return InvalidArgument("rbf: lambda must be finite and >= 0");
  if (RbfKernelHasShape(s.kernel) && (!(s.shape > 0) || !std::isfinite(s.shape)))
    return InvalidArgument("rbf: shape must be finite and > 0");
  return Status::Ok();
}

// The centring and scaling every model applies to its inputs.
struct Frame {
  std::vector<double> offset;
  double scale = 1.0;
};

Frame FrameOf(const RbfSamples& s, bool scale_inputs) {
  Frame f;
  const size_t n = s.count();
  f.offset.assign(s.dims, 0.0);
  if (!scale_inputs) return f;
  for (size_t i = 0; i < n; ++i)
    for (int k = 0; k < s.dims; ++k) f.offset[k] += s.x[i * s.dims + k];
  for (double& o : f.offset) o /= double(n);
  double ss = 0;
  for (size_t i = 0; i < n; ++i) ss += SquaredDistance(&s.x[i * s.dims], f.offset.data(), s.dims);
  const double rms = std::sqrt(ss / double(n));
  f.scale = rms > 0 ? 1.0 / rms : 1.0;
  return f;
}

std::vector<double> Scaled(const RbfSamples& s, const Frame& f) {
  std::vector<double> out(s.x.size());
  for (size_t i = 0; i < s.count(); ++i)
    for (int k = 0; k < s.dims; ++k) out[i * s.dims + k] = (s.x[i * s.dims + k] - f.offset[k]) * f.scale;
  return out;
}

// The parts of the saddle-point system: G (N x N, no lambda) and P (N x q).
struct System {
  MatrixXd g, p;
};

System BuildSystem(const std::vector<double>& xs, int d, size_t n, const RbfSettings& settings) {
  System sys;
  sys.g.resize(n, n);
  for (size_t i = 0; i < n; ++i) {
    sys.g(i, i) = RbfKernelValue(settings.kernel, settings.shape, 0.0);
    for (size_t j = i + 1; j < n; ++j) {
      const double v = RbfKernelValue(settings.kernel, settings.shape, SquaredDistance(&xs[i * d], &xs[j * d], d));
      sys.g(i, j) = sys.g(j, i) = v;
    }
  }
  const int q = PolynomialTerms(settings.polynomial, d);
  sys.p.resize(n, q);
  for (size_t i = 0; i < n; ++i) {
    if (q > 0) sys.p(i, 0) = 1.0;
    for (int k = 1; k < q; ++k) sys.p(i, k) = xs[i * d + k - 1];
  }
  return sys;
}

MatrixXd SaddleMatrix(const System& sys, double lambda) {
  const Eigen::Index n = sys.g.rows(), q = sys.p.cols();
  MatrixXd m = MatrixXd::Zero(n + q, n + q);
  m.topLeftCorner(n, n) = sys.g;
  m.topLeftCorner(n, n).diagonal().array() += lambda;
  m.topRightCorner(n, q) = sys.p;
  m.bottomLeftCorner(q, n) = sys.p.transpose();
  return m;
}

Status CheckDistinct(const std::vector<double>& xs, int d, size_t n) {
  for (size_t i = 0; i < n; ++i)
    for (size_t j = i + 1; j < n; ++j)
      if (SquaredDistance(&xs[i * d], &xs[j * d], d) <= 1e-24)
        return InvalidArgument("rbf: duplicate centres " + std::to_string(i) + " and " + std::to_string(j) +
                               " make the system singular at lambda = 0");
  return Status::Ok();
}

// Common checks and set-up of Fit() and the leave-one-out residuals.
struct Prepared {
  Frame frame;
  std::vector<double> xs;
  System sys;
  MatrixXd rhs;  // (N + q) x m
};

Result<Prepared> Prepare(const RbfSamples& samples, const RbfSettings& settings) {
  KNOTCAST_RETURN_IF_ERROR(samples.Check());
  KNOTCAST_RETURN_IF_ERROR(CheckSettings(settings));
  const size_t n = samples.count();
  const int d = samples.dims, m = samples.outputs;
  const int q = PolynomialTerms(settings.polynomial, d);
  if (n > kMaxRbfExamples) return InvalidArgument("rbf: more than " + std::to_string(kMaxRbfExamples) + " examples");
  if (n < size_t(q)) return InvalidArgument("rbf: fewer examples than polynomial terms");
  Prepared p;
  p.frame = FrameOf(samples, settings.scale_inputs);
  p.xs = Scaled(samples, p.frame);
  if (settings.lambda == 0) KNOTCAST_RETURN_IF_ERROR(CheckDistinct(p.xs, d, n));
  p.sys = BuildSystem(p.xs, d, n, settings);
  if (q > 0) {
    Eigen::ColPivHouseholderQR<MatrixXd> qr(p.sys.p);
    qr.setThreshold(1e-10);
    if (qr.rank() < q) return InvalidArgument("rbf: the examples do not determine the polynomial term (all on one line?)");
  }
  p.rhs = MatrixXd::Zero(n + q, m);
  for (size_t i = 0; i < n; ++i)
    for (int o = 0; o < m; ++o) p.rhs(i, o) = samples.y[i * m + o];
  return p;
}

}  // namespace

bool RbfKernelHasShape(RbfKernel kernel) {
  return kernel == RbfKernel::kGaussian || kernel == RbfKernel::kMultiquadric ||
         kernel == RbfKernel::kInverseMultiquadric;
}

double RbfKernelValue(RbfKernel kernel, double shape, double s) {
  const double e2 = shape * shape;
  switch (kernel) {
    case RbfKernel::kGaussian: return std::exp(-e2 * s);
    case RbfKernel::kMultiquadric: return std::sqrt(1.0 + e2 * s);
    case RbfKernel::kInverseMultiquadric: return 1.0 / std::sqrt(1.0 + e2 * s);
    case RbfKernel::kThinPlateSpline: return s > 0 ? 0.5 * s * std::log(s) : 0.0;
    case RbfKernel::kPolyharmonic3: return s * std::sqrt(s);
  }
  return 0;
}

Status RbfSamples::Check() const {
  if (dims < 1 || dims > kMaxRbfDims) return InvalidArgument("rbf: dims out of range");
  if (outputs < 1 || outputs > kMaxRbfOutputs) return InvalidArgument("rbf: outputs out of range");
  if (x.empty() || x.size() % size_t(dims) != 0) return InvalidArgument("rbf: x is not a whole number of rows");
  if (y.size() != count() * size_t(outputs)) return InvalidArgument("rbf: y does not have one row per example");
  for (double v : x)
    if (!std::isfinite(v)) return InvalidArgument("rbf: x is not finite");
  for (double v : y)
    if (!std::isfinite(v)) return InvalidArgument("rbf: y is not finite");
  return Status::Ok();
}

Result<RbfModel> RbfModel::Fit(const RbfSamples& samples, const RbfSettings& settings) {
  auto prepared = Prepare(samples, settings);
  if (!prepared.ok()) return prepared.status();
  Prepared& p = prepared.value();
  const size_t n = samples.count();
  const int d = samples.dims, m = samples.outputs;
  const int q = PolynomialTerms(settings.polynomial, d);
  const MatrixXd system = SaddleMatrix(p.sys, settings.lambda);
  Eigen::PartialPivLU<MatrixXd> lu(system);
  if (!(lu.rcond() >= kMinRcond)) return InvalidArgument("rbf: the system is singular or too ill-conditioned to solve");
  const MatrixXd sol = lu.solve(p.rhs);
  if (!sol.allFinite()) return InvalidArgument("rbf: the solve did not give finite coefficients");

  RbfModel model;
  model.settings_ = settings;
  model.dims_ = d;
  model.outputs_ = m;
  model.offset_ = p.frame.offset;
  model.scale_ = p.frame.scale;
  model.centres_ = std::move(p.xs);
  model.weights_.resize(n * m);
  for (size_t i = 0; i < n; ++i)
    for (int o = 0; o < m; ++o) model.weights_[i * m + o] = sol(i, o);
  model.poly_.resize(size_t(q) * m);
  for (int k = 0; k < q; ++k)
    for (int o = 0; o < m; ++o) model.poly_[k * m + o] = sol(n + k, o);
  return model;
}

void RbfModel::Evaluate(const double* x, double* out) const {
  const int d = dims_, m = outputs_;
  if (m == 0 || d == 0) return;  // a default-constructed model has nothing to say
  double xs[kMaxRbfDims];
  for (int k = 0; k < d; ++k) xs[k] = (x[k] - offset_[k]) * scale_;
  for (int o = 0; o < m; ++o) out[o] = 0;
  const size_t n = centre_count();
  for (size_t i = 0; i < n; ++i) {
    const double g = RbfKernelValue(settings_.kernel, settings_.shape, SquaredDistance(xs, &centres_[i * d], d));
    const double* w = &weights_[i * m];
    for (int o = 0; o < m; ++o) out[o] += g * w[o];
  }
  const int q = int(poly_.size() / size_t(m));
  for (int k = 0; k < q; ++k) {
    const double basis = k == 0 ? 1.0 : xs[k - 1];
    for (int o = 0; o < m; ++o) out[o] += basis * poly_[k * m + o];
  }
}

std::vector<double> RbfModel::Evaluate(const std::vector<double>& points) const {
  const size_t count = dims_ ? points.size() / size_t(dims_) : 0;
  std::vector<double> out(count * outputs_);
  for (size_t i = 0; i < count; ++i) Evaluate(&points[i * dims_], &out[i * outputs_]);
  return out;
}

namespace {

// The first `count` diagonal entries of A^-1 from A's factors P A = L U,
// without the rest of the inverse: (A^-1)_ii is row i of U^-1 times column
// i of L^-1 P, and both are zero above their own index, so the triangular
// solves start there (about a sixth of the inverse's work each).
std::vector<double> InverseDiagonal(const Eigen::PartialPivLU<MatrixXd>& lu, size_t count) {
  const MatrixXd& f = lu.matrixLU();  // L below the diagonal (unit), U on and above
  const Eigen::Index n = f.rows();
  const auto& to = lu.permutationP().indices();  // P e_i = e_to(i)
  std::vector<double> diagonal(count);
  Eigen::VectorXd x(n), r(n);
  for (size_t ii = 0; ii < count; ++ii) {
    const Eigen::Index i = Eigen::Index(ii), k = to(i);
    // x = L^-1 e_k: zero above k, column by column.
    x.setZero();
    x(k) = 1;
    for (Eigen::Index c = k; c + 1 < n; ++c)
      if (x(c) != 0) x.segment(c + 1, n - c - 1) -= x(c) * f.col(c).segment(c + 1, n - c - 1);
    // r = e_i^T U^-1, that is U^T r = e_i: zero above i.
    const Eigen::Index lo = std::max(i, k);
    double sum = 0;
    for (Eigen::Index j = i; j < n; ++j) {
      const double rhs = j == i ? 1.0 : -f.col(j).segment(i, j - i).dot(r.segment(i, j - i));
      r(j) = rhs / f(j, j);
      if (j >= lo) sum += r(j) * x(j);
    }
    diagonal[ii] = sum;
  }
  return diagonal;
}

}  // namespace

Result<std::vector<double>> RbfLeaveOneOutResiduals(const RbfSamples& samples, const RbfSettings& settings) {
  auto prepared = Prepare(samples, settings);
  if (!prepared.ok()) return prepared.status();
  const Prepared& p = prepared.value();
  const size_t n = samples.count();
  const int m = samples.outputs;
  Eigen::PartialPivLU<MatrixXd> lu(SaddleMatrix(p.sys, settings.lambda));
  if (!(lu.rcond() >= kMinRcond)) return InvalidArgument("rbf: the system is singular or too ill-conditioned to solve");
  const MatrixXd sol = lu.solve(p.rhs);
  const std::vector<double> diagonal = InverseDiagonal(lu, n);
  std::vector<double> e(n * m);
  for (size_t i = 0; i < n; ++i) {
    const double dii = diagonal[i];
    if (!(std::abs(dii) > 0)) return InvalidArgument("rbf: leave-one-out is undefined (a polynomial term needs every example)");
    for (int o = 0; o < m; ++o) e[i * m + o] = sol(i, o) / dii;
  }
  return e;
}

Result<RbfCrossValidation> RbfChooseByCrossValidation(const RbfSamples& samples, const RbfSettings& base,
                                                      std::vector<double> lambdas, std::vector<double> shapes) {
  KNOTCAST_RETURN_IF_ERROR(samples.Check());
  if (lambdas.empty()) {
    lambdas.push_back(0.0);
    for (int e = -10; e <= 2; ++e) lambdas.push_back(std::pow(10.0, e));
  }
  if (!RbfKernelHasShape(base.kernel)) {
    shapes = {base.shape};
  } else if (shapes.empty()) {
    for (double s = 0.25; s <= 16.0; s *= 2) shapes.push_back(s);
  }
  for (double l : lambdas)
    if (!(l >= 0) || !std::isfinite(l)) return InvalidArgument("rbf: candidate lambda must be finite and >= 0");
  const size_t n = samples.count();
  const int d = samples.dims, m = samples.outputs;
  const int q = PolynomialTerms(base.polynomial, d);
  if (n > kMaxRbfExamples) return InvalidArgument("rbf: more than " + std::to_string(kMaxRbfExamples) + " examples");
  if (n <= size_t(q)) return InvalidArgument("rbf: cross-validation needs more examples than polynomial terms");
  const Frame frame = FrameOf(samples, base.scale_inputs);
  const std::vector<double> xs = Scaled(samples, frame);
  const bool distinct = CheckDistinct(xs, d, n).ok();
  MatrixXd y(n, m);
  for (size_t i = 0; i < n; ++i)
    for (int o = 0; o < m; ++o) y(i, o) = samples.y[i * m + o];

  RbfCrossValidation best;
  best.loo_rms = std::numeric_limits<double>::infinity();
  std::vector<double> residuals;
  for (double shape : shapes) {
    RbfSettings s = base;
    s.shape = shape;
    if (!CheckSettings(s).ok()) return InvalidArgument("rbf: candidate shape must be finite and > 0");
    const System sys = BuildSystem(xs, d, n, s);
    // Restricted to the null space Z of P^T the saddle system is an ordinary
    // one: c = Z (Z^T (G + lambda I) Z)^-1 Z^T y, and Z (..)^-1 Z^T is the
    // top-left block of M^-1 that Rippa's formula reads. With
    // Z^T G Z = U diag(sigma) U^T every lambda costs O(N^2).
    MatrixXd z;
    if (q > 0) {
      Eigen::ColPivHouseholderQR<MatrixXd> qr(sys.p);
      if (qr.rank() < q) return InvalidArgument("rbf: the examples do not determine the polynomial term");
      const MatrixXd full_q = qr.householderQ();
      z = full_q.rightCols(n - q);
    } else {
      z = MatrixXd::Identity(n, n);
    }
    Eigen::SelfAdjointEigenSolver<MatrixXd> eig(z.transpose() * sys.g * z);
    if (eig.info() != Eigen::Success) continue;
    const VectorXd sigma = eig.eigenvalues();
    const MatrixXd w = z * eig.eigenvectors();
    const MatrixXd wty = w.transpose() * y;
    const double sigma_scale = std::max(sigma.cwiseAbs().maxCoeff(), 1e-300);
    for (double lambda : lambdas) {
      if (lambda == 0 && !distinct) continue;
      const VectorXd shifted = sigma.array() + lambda;
      if (shifted.cwiseAbs().minCoeff() < sigma_scale * kMinRcond * 100) continue;  // singular candidate
      const VectorXd inv = shifted.cwiseInverse();
      const MatrixXd c = w * (inv.asDiagonal() * wty);
      const VectorXd diag = w.array().square().matrix() * inv;
      double ss = 0;
      bool finite = true;
      residuals.resize(n * m);
      for (size_t i = 0; i < n && finite; ++i) {
        if (!(std::abs(diag(i)) > 0)) finite = false;
        for (int o = 0; o < m && finite; ++o) {
          const double e = c(i, o) / diag(i);
          finite = std::isfinite(e);
          ss += e * e;
          residuals[i * m + o] = e;
        }
      }
      if (!finite) continue;
      const double rms = std::sqrt(ss / double(n * m));
      if (rms < best.loo_rms) {
        best.loo_rms = rms;
        best.settings = s;
        best.settings.lambda = lambda;
        best.residuals.swap(residuals);
      }
    }
  }
  if (!std::isfinite(best.loo_rms)) return InvalidArgument("rbf: every candidate is singular");
  return best;
}

// ---------------------------------------------------------------------------
// Evaluation on a pixel grid.

namespace {

// Bound on the spectral norm of the Hessian of G(|u - t|) (scaled units)
// for |u - t| in [rmin, rmax]; infinity where it has none.
double HessianBound(RbfKernel kernel, double shape, double rmin, double rmax) {
  const double e2 = shape * shape;
  switch (kernel) {
    case RbfKernel::kGaussian: return 2 * e2;
    case RbfKernel::kMultiquadric:
    case RbfKernel::kInverseMultiquadric: return e2;
    case RbfKernel::kPolyharmonic3: return 6 * rmax;
    case RbfKernel::kThinPlateSpline: {
      // Eigenvalues 2 log r + 3 (radial) and 2 log r + 1 (tangential), monotone in r.
      if (!(rmin > 0)) return std::numeric_limits<double>::infinity();
      const double a = std::log(rmin), b = std::log(rmax);
      return std::max({std::abs(2 * a + 3), std::abs(2 * b + 3), std::abs(2 * a + 1), std::abs(2 * b + 1)});
    }
  }
  return std::numeric_limits<double>::infinity();
}

// Bound on |dG/dr| for r in [rmin, rmax].
double SlopeBound(RbfKernel kernel, double shape, double rmin, double rmax) {
  switch (kernel) {
    case RbfKernel::kGaussian: return 0.8578 * shape;  // max of 2 e^2 r exp(-e^2 r^2) = sqrt(2/e) e
    case RbfKernel::kMultiquadric: return shape;
    case RbfKernel::kInverseMultiquadric: return 0.3850 * shape;  // 2 / 3^1.5
    case RbfKernel::kPolyharmonic3: return 3 * rmax * rmax;
    case RbfKernel::kThinPlateSpline: {
      auto g = [](double r) { return r > 0 ? std::abs(r * (2 * std::log(r) + 1)) : 0.0; };
      double v = std::max(g(rmin), g(rmax));
      const double turn = std::exp(-1.5);  // where r (2 log r + 1) has its minimum
      if (rmin < turn && turn < rmax) v = std::max(v, g(turn));
      return v;
    }
  }
  return std::numeric_limits<double>::infinity();
}

}  // namespace

Result<RbfGrid> EvaluateOnGrid(const RbfModel& model, int width, int height, int lattice_step) {
  if (model.dims() != 2) return InvalidArgument("rbf: a grid needs a model of two inputs");
  if (width < 1 || height < 1 || width > 16384 || height > 16384) return InvalidArgument("rbf: grid size out of range");
  if (lattice_step < 1 || lattice_step > 1024) return InvalidArgument("rbf: lattice step out of range");
  const int m = model.outputs();
  // Sizes alone allow 16384^2 x 4096 floats (4.4 TB).
  if (m < 1 || size_t(width) * size_t(height) * size_t(m) > kMaxRbfGridValues)
    return InvalidArgument("rbf: grid of more than " + std::to_string(kMaxRbfGridValues) + " values");
  RbfGrid grid;
  grid.width = width, grid.height = height, grid.outputs = m;
  grid.values.resize(size_t(width) * height * m);
  std::vector<double> out(m);
  if (lattice_step == 1) {
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x) {
        const double p[2] = {double(x), double(y)};
        model.Evaluate(p, out.data());
        for (int o = 0; o < m; ++o) grid.values[(size_t(y) * width + x) * m + o] = float(out[o]);
      }
    return grid;
  }
  // Lattice lines: multiples of the step, and the last pixel.
  auto lines = [&](int size) {
    std::vector<int> v;
    for (int i = 0; i < size; i += lattice_step) v.push_back(i);
    if (v.back() != size - 1) v.push_back(size - 1);
    return v;
  };
  const std::vector<int> xs = lines(width), ys = lines(height);
  std::vector<double> node(xs.size() * ys.size() * m);
  for (size_t j = 0; j < ys.size(); ++j)
    for (size_t i = 0; i < xs.size(); ++i) {
      const double p[2] = {double(xs[i]), double(ys[j])};
      model.Evaluate(p, &node[(j * xs.size() + i) * m]);
    }
  for (size_t j = 0; j < ys.size(); ++j) {
    const int y0 = ys[j], y1 = j + 1 < ys.size() ? ys[j + 1] : ys[j];
    for (int y = y0; y < (j + 1 < ys.size() ? y1 : y0 + 1); ++y) {
      const double fy = y1 > y0 ? double(y - y0) / (y1 - y0) : 0.0;
      const size_t jn = j + 1 < ys.size() ? j + 1 : j;
      for (size_t i = 0; i < xs.size(); ++i) {
        const int x0 = xs[i], x1 = i + 1 < xs.size() ? xs[i + 1] : xs[i];
        const size_t in = i + 1 < xs.size() ? i + 1 : i;
        for (int x = x0; x < (i + 1 < xs.size() ? x1 : x0 + 1); ++x) {
          const double fx = x1 > x0 ? double(x - x0) / (x1 - x0) : 0.0;
          for (int o = 0; o < m; ++o) {
            const double a = node[(j * xs.size() + i) * m + o], b = node[(j * xs.size() + in) * m + o];
            const double c = node[(jn * xs.size() + i) * m + o], d = node[(jn * xs.size() + in) * m + o];
            const double v = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d);
            grid.values[(size_t(y) * width + x) * m + o] = float(v);
          }
        }
      }
    }
  }
  // The bound, cell by cell: the polynomial part is bilinear and exact; each
  // kernel term errs by at most (hx^2 + hy^2) / 8 times its Hessian bound, or
  // by its slope bound times the cell diagonal where the Hessian has none.
  const double k = model.scale();
  const RbfKernel kernel = model.settings().kernel;
  const double shape = model.settings().shape;
  const std::vector<double>& centres = model.scaled_centres();
  const std::vector<double>& weights = model.weights();
  const size_t n = model.centre_count();
  std::vector<double> per_output(m);
  double bound = 0;
  // A single lattice row (or column) is a row of cells of no height.
  const size_t cell_rows = std::max<size_t>(1, ys.size() - 1), cell_cols = std::max<size_t>(1, xs.size() - 1);
  for (size_t j = 0; j < cell_rows; ++j)
    for (size_t i = 0; i < cell_cols; ++i) {
      const size_t jn = std::min(j + 1, ys.size() - 1), in = std::min(i + 1, xs.size() - 1);
      const double hx = xs[in] - xs[i], hy = ys[jn] - ys[j];
      const double ux0 = (xs[i] - model.offset()[0]) * k, ux1 = (xs[in] - model.offset()[0]) * k;
      const double uy0 = (ys[j] - model.offset()[1]) * k, uy1 = (ys[jn] - model.offset()[1]) * k;
      std::fill(per_output.begin(), per_output.end(), 0.0);
      for (size_t a = 0; a < n; ++a) {
        const double cx = centres[a * 2], cy = centres[a * 2 + 1];
        const double dx = std::max({ux0 - cx, 0.0, cx - ux1}), dy = std::max({uy0 - cy, 0.0, cy - uy1});
        const double rmin = std::hypot(dx, dy);
        const double rmax = std::hypot(std::max(std::abs(cx - ux0), std::abs(cx - ux1)),
                                       std::max(std::abs(cy - uy0), std::abs(cy - uy1)));
        const double by_hessian = (hx * hx + hy * hy) / 8 * k * k * HessianBound(kernel, shape, rmin, rmax);
        const double by_slope = std::hypot(hx, hy) * k * SlopeBound(kernel, shape, rmin, rmax);
        const double b = std::min(by_hessian, by_slope);
        for (int o = 0; o < m; ++o) per_output[o] += std::abs(weights[a * m + o]) * b;
      }
      for (double v : per_output) bound = std::max(bound, v);
    }
  grid.error_bound = bound;
  return grid;
}

// ---------------------------------------------------------------------------
// Hyper Basis Functions.

class HyperBfTrainer {
 public:
  HyperBfTrainer(const RbfSamples& samples, const HyperBfSettings& settings) : samples_(samples), settings_(settings) {}

  Status Check() const {
    KNOTCAST_RETURN_IF_ERROR(samples_.Check());
    const size_t n = samples_.count();
    if (n > kMaxRbfExamples) return InvalidArgument("hyperbf: too many examples");
    if (settings_.centres < 1 || size_t(settings_.centres) > n)
      return InvalidArgument("hyperbf: centres must be between 1 and the number of examples");
    if (RbfKernelHasShape(settings_.kernel) && (!(settings_.shape > 0) || !std::isfinite(settings_.shape)))
      return InvalidArgument("hyperbf: shape must be finite and > 0");
    if (settings_.iterations < 0 || settings_.iterations > 10000000) return InvalidArgument("hyperbf: iterations out of range");
    if (!(settings_.step > 0) || !(settings_.change_size > 0) || !(settings_.temperature >= 0) ||
        !(settings_.ridge >= 0) || !std::isfinite(settings_.step) || !std::isfinite(settings_.change_size) ||
        !std::isfinite(settings_.temperature) || !std::isfinite(settings_.ridge))
      return InvalidArgument("hyperbf: step, change size, temperature and ridge must be finite and positive");
    return Status::Ok();
  }

  // Same frame as RbfModel; farthest-point centres; W = shape I.
  HyperBfModel Initial() const {
    HyperBfModel model;
    model.settings_ = settings_;
    const int d = samples_.dims, m = samples_.outputs;
    model.dims_ = d, model.outputs_ = m;
    const Frame frame = FrameOf(samples_, true);
    model.offset_ = frame.offset;
    model.scale_ = frame.scale;
    const std::vector<double> xs = Scaled(samples_, frame);
    const size_t n = samples_.count();
    std::mt19937_64 rng(settings_.seed);
    std::vector<double> nearest(n, std::numeric_limits<double>::infinity());
    size_t pick = std::uniform_int_distribution<size_t>(0, n - 1)(rng);
    for (int a = 0; a < settings_.centres; ++a) {
      model.centres_.insert(model.centres_.end(), &xs[pick * d], &xs[pick * d] + d);
      for (size_t i = 0; i < n; ++i) nearest[i] = std::min(nearest[i], SquaredDistance(&xs[i * d], &xs[pick * d], d));
      pick = size_t(std::max_element(nearest.begin(), nearest.end()) - nearest.begin());
    }
    model.metric_.assign(size_t(d) * d, 0.0);
    for (int k = 0; k < d; ++k) model.metric_[k * d + k] = RbfKernelHasShape(settings_.kernel) ? settings_.shape : 1.0;
    model.coef_.assign(size_t(settings_.centres) * m, 0.0);
    model.poly_.assign(size_t(PolynomialTerms(settings_.polynomial, d)) * m, 0.0);
    SolveCoefficients(&model);
    return model;
  }

  // Least squares for the coefficients and the polynomial, which enter linearly.
  void SolveCoefficients(HyperBfModel* model) const {
    const int d = samples_.dims, m = samples_.outputs;
    const int nc = settings_.centres, q = PolynomialTerms(settings_.polynomial, d);
    const size_t n = samples_.count();
    MatrixXd phi(n, nc + q);
    MatrixXd y(n, m);
    std::vector<double> xs(d);
    for (size_t i = 0; i < n; ++i) {
      ScaledInput(*model, &samples_.x[i * d], xs.data());
      for (int a = 0; a < nc; ++a) phi(i, a) = RbfKernelValue(settings_.kernel, 1.0, MetricDistance(*model, xs.data(), a));
      for (int k = 0; k < q; ++k) phi(i, nc + k) = k == 0 ? 1.0 : xs[k - 1];
      for (int o = 0; o < m; ++o) y(i, o) = samples_.y[i * m + o];
    }
    MatrixXd normal = phi.transpose() * phi;
    const double ridge = settings_.ridge * std::max(normal.trace() / double(nc + q), 1e-300);
    normal.diagonal().array() += ridge;
    const MatrixXd beta = normal.ldlt().solve(phi.transpose() * y);
    if (!beta.allFinite()) return;  // keep the previous coefficients
    for (int a = 0; a < nc; ++a)
      for (int o = 0; o < m; ++o) model->coef_[a * m + o] = beta(a, o);
    for (int k = 0; k < q; ++k)
      for (int o = 0; o < m; ++o) model->poly_[k * m + o] = beta(nc + k, o);
  }

  void SteepestDescent(HyperBfModel* model, HyperBfTrace* trace) const {
    std::vector<double> grad;
    double error = model->ErrorAndGradient(samples_, &grad);
    double step = settings_.step;
    for (int it = 0; it < settings_.iterations; ++it) {
      std::vector<double> p = model->Parameters();
      const std::vector<double> before = p;
      for (size_t k = 0; k < p.size(); ++k) p[k] -= step * grad[k];
      model->SetParameters(p);
      std::vector<double> next_grad;
      const double next = model->ErrorAndGradient(samples_, &next_grad);
      if (std::isfinite(next) && next < error) {
        error = next;
        grad.swap(next_grad);
        step *= 1.1;
      } else {
        model->SetParameters(before);
        step *= 0.5;
      }
      if (trace) trace->error.push_back(error);
    }
  }

  void RandomChange(HyperBfModel* model, HyperBfTrace* trace) const {
    std::mt19937_64 rng(settings_.seed ^ 0x9E3779B97F4A7C15ull);
    std::normal_distribution<double> noise(0.0, settings_.change_size);
    std::uniform_real_distribution<double> unit(0.0, 1.0);
    const int d = samples_.dims;
    const bool metric = settings_.metric != HyperBfMetric::kFixed;
    const int blocks = (settings_.move_centres ? settings_.centres : 0) + (metric ? 1 : 0);
    double error = model->MeanSquaredError(samples_);
    const double t0 = settings_.temperature * error;
    HyperBfModel best = *model;
    double best_error = error;
    for (int it = 0; it < settings_.iterations && blocks > 0; ++it) {
      HyperBfModel trial = *model;
      const int block = std::uniform_int_distribution<int>(0, blocks - 1)(rng);
      if (settings_.move_centres && block < settings_.centres) {
        for (int k = 0; k < d; ++k) trial.centres_[block * d + k] += noise(rng);
      } else {
        for (int r = 0; r < d; ++r)
          for (int c = 0; c < d; ++c)
            if (r == c || settings_.metric == HyperBfMetric::kFull) trial.metric_[r * d + c] += noise(rng);
      }
      SolveCoefficients(&trial);
      const double e = trial.MeanSquaredError(samples_);
      const double temperature = t0 * (1.0 - double(it) / settings_.iterations);
      bool accept = std::isfinite(e) && e < error;
      if (!accept && std::isfinite(e) && temperature > 0 && unit(rng) < std::exp(-(e - error) / temperature)) {
        accept = true;
        if (trace) ++trace->accepted_rises;
      }
      if (accept) {
        *model = std::move(trial);
        error = e;
        if (error < best_error) best = *model, best_error = error;
      }
      if (trace) trace->error.push_back(error);
    }
    *model = std::move(best);
  }

  static void ScaledInput(const HyperBfModel& m, const double* x, double* xs) {
    for (int k = 0; k < m.dims_; ++k) xs[k] = (x[k] - m.offset_[k]) * m.scale_;
  }
  // |W (x - t_a)|^2 for a scaled input.
  static double MetricDistance(const HyperBfModel& m, const double* xs, int a) {
    const int d = m.dims_;
    double s = 0;
    for (int r = 0; r < d; ++r) {
      double v = 0;
      for (int c = 0; c < d; ++c) v += m.metric_[r * d + c] * (xs[c] - m.centres_[a * d + c]);
      s += v * v;
    }
    return s;
  }

 private:
  const RbfSamples& samples_;
  const HyperBfSettings& settings_;
};

Result<HyperBfModel> HyperBfModel::Initial(const RbfSamples& samples, const HyperBfSettings& settings) {
  HyperBfTrainer trainer(samples, settings);
  KNOTCAST_RETURN_IF_ERROR(trainer.Check());
  return trainer.Initial();
}

Result<HyperBfModel> HyperBfModel::Train(const RbfSamples& samples, const HyperBfSettings& settings,
                                         HyperBfMethod method, HyperBfTrace* trace) {
  HyperBfTrainer trainer(samples, settings);
  KNOTCAST_RETURN_IF_ERROR(trainer.Check());
  HyperBfModel model = trainer.Initial();
  if (trace) trace->error.assign(1, model.MeanSquaredError(samples));
  if (method == HyperBfMethod::kSteepestDescent) {
    trainer.SteepestDescent(&model, trace);
  } else {
    trainer.RandomChange(&model, trace);
  }
  return model;
}

void HyperBfModel::Evaluate(const double* x, double* out) const {
  if (outputs_ == 0 || dims_ == 0) return;  // default-constructed
  double xs[kMaxRbfDims];
  HyperBfTrainer::ScaledInput(*this, x, xs);
  const int m = outputs_;
  for (int o = 0; o < m; ++o) out[o] = 0;
  const int nc = int(coef_.size() / size_t(m));
  for (int a = 0; a < nc; ++a) {
    const double g = RbfKernelValue(settings_.kernel, 1.0, HyperBfTrainer::MetricDistance(*this, xs, a));
    for (int o = 0; o < m; ++o) out[o] += g * coef_[a * m + o];
  }
  const int q = int(poly_.size() / size_t(m));
  for (int k = 0; k < q; ++k)
    for (int o = 0; o < m; ++o) out[o] += (k == 0 ? 1.0 : xs[k - 1]) * poly_[k * m + o];
}

double HyperBfModel::MeanSquaredError(const RbfSamples& samples) const {
  const size_t n = samples.count();
  if (n == 0 || samples.dims != dims_ || samples.outputs != outputs_) return std::numeric_limits<double>::quiet_NaN();
  std::vector<double> out(outputs_);
  double ss = 0;
  for (size_t i = 0; i < n; ++i) {
    Evaluate(&samples.x[i * dims_], out.data());
    for (int o = 0; o < outputs_; ++o) {
      const double e = samples.y[i * outputs_ + o] - out[o];
      ss += e * e;
    }
  }
  return ss / double(n);
}

std::vector<double> HyperBfModel::Parameters() const {
  std::vector<double> p(coef_);
  p.insert(p.end(), poly_.begin(), poly_.end());
  if (settings_.move_centres) p.insert(p.end(), centres_.begin(), centres_.end());
  if (settings_.metric == HyperBfMetric::kDiagonal) {
    for (int k = 0; k < dims_; ++k) p.push_back(metric_[k * dims_ + k]);
  } else if (settings_.metric == HyperBfMetric::kFull) {
    p.insert(p.end(), metric_.begin(), metric_.end());
  }
  return p;
}

void HyperBfModel::SetParameters(const std::vector<double>& p) {
  if (p.size() != Parameters().size()) return;
  size_t at = 0;
  for (double& v : coef_) v = p[at++];
  for (double& v : poly_) v = p[at++];
  if (settings_.move_centres)
    for (double& v : centres_) v = p[at++];
  if (settings_.metric == HyperBfMetric::kDiagonal) {
    for (int k = 0; k < dims_; ++k) metric_[k * dims_ + k] = p[at++];
  } else if (settings_.metric == HyperBfMetric::kFull) {
    for (double& v : metric_) v = p[at++];
  }
}

double HyperBfModel::ErrorAndGradient(const RbfSamples& samples, std::vector<double>* gradient) const {
  const int d = dims_, m = outputs_;
  if (m == 0 || samples.dims != d || samples.outputs != m || samples.count() == 0) {
    if (gradient) gradient->clear();
    return std::numeric_limits<double>::quiet_NaN();
  }
  const int nc = int(coef_.size() / size_t(m)), q = int(poly_.size() / size_t(m));
  const size_t n = samples.count();
  std::vector<double> g_coef(coef_.size(), 0.0), g_poly(poly_.size(), 0.0), g_centre(centres_.size(), 0.0),
      g_metric(metric_.size(), 0.0);
  std::vector<double> xs(d), out(m), e(m), z(size_t(nc) * d), v(size_t(nc) * d), sq(nc), g(nc);
  double ss = 0;
  for (size_t i = 0; i < n; ++i) {
    HyperBfTrainer::ScaledInput(*this, &samples.x[i * d], xs.data());
    // f(x) as Evaluate() computes it, keeping each centre's z = x - t,
    // v = W z and s = |v|^2 for the derivatives.
    std::fill(out.begin(), out.end(), 0.0);
    for (int a = 0; a < nc; ++a) {
      double* za = &z[size_t(a) * d];
      double* va = &v[size_t(a) * d];
      for (int c = 0; c < d; ++c) za[c] = xs[c] - centres_[a * d + c];
      sq[a] = 0;
      for (int r = 0; r < d; ++r) {
        va[r] = 0;
        for (int c = 0; c < d; ++c) va[r] += metric_[r * d + c] * za[c];
        sq[a] += va[r] * va[r];
      }
      g[a] = RbfKernelValue(settings_.kernel, 1.0, sq[a]);
      for (int o = 0; o < m; ++o) out[o] += g[a] * coef_[a * m + o];
    }
    for (int k = 0; k < q; ++k)
      for (int o = 0; o < m; ++o) out[o] += (k == 0 ? 1.0 : xs[k - 1]) * poly_[k * m + o];
    for (int o = 0; o < m; ++o) e[o] = samples.y[i * m + o] - out[o], ss += e[o] * e[o];
    for (int k = 0; k < q; ++k)
      for (int o = 0; o < m; ++o) g_poly[k * m + o] -= 2 * e[o] * (k == 0 ? 1.0 : xs[k - 1]);
    for (int a = 0; a < nc; ++a) {
      const double* za = &z[size_t(a) * d];
      const double* va = &v[size_t(a) * d];
      double ga = 0;  // sum_o e_o c_ao
      for (int o = 0; o < m; ++o) g_coef[a * m + o] -= 2 * e[o] * g[a], ga += e[o] * coef_[a * m + o];
      // dH/ds = -2 ga G'(s); ds/dt = -2 W^T v; ds/dW = 2 v z^T.
      const double dh_ds = -2 * ga * KernelSlope(settings_.kernel, 1.0, sq[a]);
      for (int c = 0; c < d; ++c) {
        double wtv = 0;
        for (int r = 0; r < d; ++r) wtv += metric_[r * d + c] * va[r];
        g_centre[a * d + c] += dh_ds * -2 * wtv;
      }
      for (int r = 0; r < d; ++r)
        for (int c = 0; c < d; ++c) g_metric[r * d + c] += dh_ds * 2 * va[r] * za[c];
    }
  }
  if (gradient) {
    const double inv = 1.0 / double(n);
    gradient->clear();
    for (double g : g_coef) gradient->push_back(g * inv);
    for (double g : g_poly) gradient->push_back(g * inv);
    if (settings_.move_centres)
      for (double g : g_centre) gradient->push_back(g * inv);
    if (settings_.metric == HyperBfMetric::kDiagonal) {
      for (int k = 0; k < d; ++k) gradient->push_back(g_metric[k * d + k] * inv);
    } else if (settings_.metric == HyperBfMetric::kFull) {
      for (double g : g_metric) gradient->push_back(g * inv);
    }
  }
  return ss / double(n);
}

}  // namespace knotcast
