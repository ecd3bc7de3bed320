// The RBF / HyperBF module against references: interpolation at the nodes,
// affine reproduction, convergence on Franke's function, closed-form
// leave-one-out against refits, clear errors on singular systems, the grid
// evaluator's bound, and HyperBF training by both methods.
#include "knotcast/rbf.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

namespace knotcast {
namespace {

double Halton(int i, int base) {
  double f = 1, r = 0;
  for (int k = i; k > 0; k /= base) f /= base, r += f * (k % base);
  return r;
}

double Franke(double x, double y) {
  return 0.75 * std::exp(-(std::pow(9 * x - 2, 2) + std::pow(9 * y - 2, 2)) / 4) +
         0.75 * std::exp(-std::pow(9 * x + 1, 2) / 49 - (9 * y + 1) / 10) +
         0.5 * std::exp(-(std::pow(9 * x - 7, 2) + std::pow(9 * y - 3, 2)) / 4) -
         0.2 * std::exp(-std::pow(9 * x - 4, 2) - std::pow(9 * y - 7, 2));
}

RbfSamples FrankeSamples(int n, int offset = 1) {
  RbfSamples s;
  s.dims = 2, s.outputs = 1;
  for (int i = 0; i < n; ++i) {
    const double x = Halton(i + offset, 2), y = Halton(i + offset, 3);
    s.x.push_back(x), s.x.push_back(y);
    s.y.push_back(Franke(x, y));
  }
  return s;
}

// Random 3-D inputs with two smooth outputs.
RbfSamples Random3d(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-2, 3);
  RbfSamples s;
  s.dims = 3, s.outputs = 2;
  for (int i = 0; i < n; ++i) {
    const double a = u(rng), b = u(rng), c = u(rng);
    s.x.insert(s.x.end(), {a, b, c});
    s.y.push_back(std::sin(a) + 0.3 * b * c);
    s.y.push_back(std::cos(b) - 0.2 * a);
  }
  return s;
}

struct KernelCase {
  RbfKernel kernel;
  RbfPolynomial polynomial;
  double shape;
};

const KernelCase kKernels[] = {
    {RbfKernel::kGaussian, RbfPolynomial::kNone, 2.0},
    {RbfKernel::kMultiquadric, RbfPolynomial::kConstant, 1.0},
    {RbfKernel::kInverseMultiquadric, RbfPolynomial::kNone, 1.0},
    {RbfKernel::kThinPlateSpline, RbfPolynomial::kLinear, 1.0},
    {RbfKernel::kPolyharmonic3, RbfPolynomial::kLinear, 1.0},
};

TEST(Rbf, InterpolatesExactlyAtTheNodes) {
  const RbfSamples s = Random3d(60, 7);
  for (const KernelCase& k : kKernels) {
    RbfSettings settings;
    settings.kernel = k.kernel, settings.polynomial = k.polynomial, settings.shape = k.shape;
    auto model = RbfModel::Fit(s, settings);
    ASSERT_TRUE(model.ok()) << model.status().message();
    std::vector<double> out(2);
    double worst = 0;
    for (size_t i = 0; i < s.count(); ++i) {
      model->Evaluate(&s.x[i * 3], out.data());
      for (int o = 0; o < 2; ++o) worst = std::max(worst, std::abs(out[o] - s.y[i * 2 + o]));
    }
    EXPECT_LT(worst, 1e-8) << "kernel " << int(k.kernel);
  }
}

TEST(Rbf, SplinesWithALinearTermReproduceAnyAffineMap) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0, 700);
  for (RbfKernel kernel : {RbfKernel::kThinPlateSpline, RbfKernel::kPolyharmonic3}) {
    RbfSamples s;
    s.dims = 2, s.outputs = 2;
    auto affine = [](double x, double y, double* out) {
      out[0] = 1.02 * x - 0.07 * y + 13.5;
      out[1] = 0.05 * x + 0.97 * y - 4.25;
    };
    for (int i = 0; i < 40; ++i) {
      const double x = u(rng), y = u(rng);
      double out[2];
      affine(x, y, out);
      s.x.insert(s.x.end(), {x, y});
      s.y.insert(s.y.end(), {out[0], out[1]});
    }
    RbfSettings settings;
    settings.kernel = kernel;
    auto model = RbfModel::Fit(s, settings);
    ASSERT_TRUE(model.ok()) << model.status().message();
    for (int i = 0; i < 200; ++i) {
      const double p[2] = {u(rng) * 1.2 - 70, u(rng) * 1.2 - 70};
      double want[2], got[2];
      affine(p[0], p[1], want);
      model->Evaluate(p, got);
      EXPECT_NEAR(got[0], want[0], 1e-7);
      EXPECT_NEAR(got[1], want[1], 1e-7);
    }
  }
}

TEST(Rbf, FrankeErrorFallsAsExamplesGrow) {
  std::printf("  N     RMS error on a 41x41 grid (TPS + linear, lambda 0)\n");
  double previous = 1e9;
  for (int n : {25, 50, 100, 200, 400, 800}) {
    RbfSettings settings;  // thin-plate spline, linear term
    auto model = RbfModel::Fit(FrankeSamples(n), settings);
    ASSERT_TRUE(model.ok()) << model.status().message();
    double ss = 0;
    int count = 0;
    for (int j = 0; j <= 40; ++j)
      for (int i = 0; i <= 40; ++i) {
        const double p[2] = {i / 40.0, j / 40.0};
        double v;
        model->Evaluate(p, &v);
        ss += std::pow(v - Franke(p[0], p[1]), 2), ++count;
      }
    const double rms = std::sqrt(ss / count);
    std::printf("  %-5d %.2e\n", n, rms);
    EXPECT_LT(rms, previous * 0.8) << "N = " << n;
    previous = rms;
  }
  EXPECT_LT(previous, 2e-3);
}

// y_i - f_{-i}(x_i) by N honest refits.
std::vector<double> BruteForceLoo(const RbfSamples& s, const RbfSettings& settings) {
  std::vector<double> e;
  for (size_t i = 0; i < s.count(); ++i) {
    RbfSamples rest;
    rest.dims = s.dims, rest.outputs = s.outputs;
    for (size_t j = 0; j < s.count(); ++j) {
      if (j == i) continue;
      rest.x.insert(rest.x.end(), &s.x[j * s.dims], &s.x[j * s.dims] + s.dims);
      rest.y.insert(rest.y.end(), &s.y[j * s.outputs], &s.y[j * s.outputs] + s.outputs);
    }
    auto model = RbfModel::Fit(rest, settings);
    EXPECT_TRUE(model.ok()) << model.status().message();
    std::vector<double> out(s.outputs);
    model->Evaluate(&s.x[i * s.dims], out.data());
    for (int o = 0; o < s.outputs; ++o) e.push_back(s.y[i * s.outputs + o] - out[o]);
  }
  return e;
}

TEST(Rbf, ClosedFormLeaveOneOutEqualsRefits) {
  const RbfSamples s = Random3d(45, 11);
  const KernelCase cases[] = {{RbfKernel::kThinPlateSpline, RbfPolynomial::kLinear, 1.0},
                              {RbfKernel::kGaussian, RbfPolynomial::kNone, 1.5},
                              {RbfKernel::kMultiquadric, RbfPolynomial::kConstant, 0.7},
                              {RbfKernel::kPolyharmonic3, RbfPolynomial::kLinear, 1.0}};
  for (const KernelCase& k : cases) {
    for (double lambda : {0.0, 1e-3, 0.3}) {
      RbfSettings settings;
      settings.kernel = k.kernel, settings.polynomial = k.polynomial, settings.shape = k.shape;
      settings.lambda = lambda;
      settings.scale_inputs = false;  // refits must see the same frame as the full fit
      auto closed = RbfLeaveOneOutResiduals(s, settings);
      ASSERT_TRUE(closed.ok()) << closed.status().message();
      const std::vector<double> brute = BruteForceLoo(s, settings);
      ASSERT_EQ(closed->size(), brute.size());
      for (size_t i = 0; i < brute.size(); ++i)
        EXPECT_NEAR((*closed)[i], brute[i], 1e-7 * (1 + std::abs(brute[i]))) << "kernel " << int(k.kernel);
    }
  }
}

TEST(Rbf, CrossValidationPicksTheLeastLeaveOneOutError) {
  // Noisy Franke samples: some smoothing must win over exact interpolation.
  RbfSamples s = FrankeSamples(120);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> noise(0, 0.05);
  for (double& v : s.y) v += noise(rng);
  const std::vector<double> lambdas = {0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0};
  const std::vector<double> shapes = {0.5, 1.0, 2.0, 4.0};
  for (RbfKernel kernel : {RbfKernel::kThinPlateSpline, RbfKernel::kGaussian}) {
    RbfSettings base;
    base.kernel = kernel;
    base.polynomial = kernel == RbfKernel::kGaussian ? RbfPolynomial::kConstant : RbfPolynomial::kLinear;
    auto cv = RbfChooseByCrossValidation(s, base, lambdas, shapes);
    ASSERT_TRUE(cv.ok()) << cv.status().message();
    EXPECT_GT(cv->settings.lambda, 0.0) << "noise should be smoothed";
    // The eigen-based figure agrees with the LU-based residuals, and no
    // candidate does better.
    auto rms_of = [&](const RbfSettings& st) {
      auto e = RbfLeaveOneOutResiduals(s, st);
      if (!e.ok()) return 1e300;
      double ss = 0;
      for (double v : *e) ss += v * v;
      return std::sqrt(ss / e->size());
    };
    EXPECT_NEAR(cv->loo_rms, rms_of(cv->settings), 1e-6 * cv->loo_rms);
    // So do the residuals it returns, one by one.
    auto lu = RbfLeaveOneOutResiduals(s, cv->settings);
    ASSERT_TRUE(lu.ok());
    ASSERT_EQ(cv->residuals.size(), lu->size());
    for (size_t i = 0; i < lu->size(); ++i) EXPECT_NEAR(cv->residuals[i], (*lu)[i], 1e-6 * cv->loo_rms) << i;
    for (double lambda : lambdas)
      for (double shape : shapes) {
        RbfSettings st = base;
        st.lambda = lambda, st.shape = shape;
        EXPECT_GE(rms_of(st), cv->loo_rms * (1 - 1e-6));
      }
  }
}

TEST(Rbf, SingularSystemsAreErrorsNotGarbage) {
  RbfSamples s = FrankeSamples(20);
  s.x.insert(s.x.end(), {s.x[6], s.x[7]});  // a second copy of example 3
  s.y.push_back(s.y[3] + 0.1);
  RbfSettings settings;
  auto model = RbfModel::Fit(s, settings);
  ASSERT_FALSE(model.ok());
  EXPECT_EQ(model.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(model.status().message().find("duplicate"), std::string::npos);
  settings.lambda = 1e-3;  // regularised, the duplicate is just two noisy samples
  EXPECT_TRUE(RbfModel::Fit(s, settings).ok());

  RbfSamples line;  // collinear points cannot fix a plane
  line.dims = 2, line.outputs = 1;
  for (int i = 0; i < 10; ++i) line.x.insert(line.x.end(), {double(i), 2.0 * i}), line.y.push_back(i);
  EXPECT_FALSE(RbfModel::Fit(line, RbfSettings{}).ok());

  RbfSettings flat;  // a Gaussian so wide the matrix is numerically singular
  flat.kernel = RbfKernel::kGaussian, flat.polynomial = RbfPolynomial::kNone, flat.shape = 1e-3;
  EXPECT_FALSE(RbfModel::Fit(FrankeSamples(60), flat).ok());
}

TEST(Rbf, RejectsBadInput) {
  RbfSamples s = FrankeSamples(10);
  s.y.pop_back();
  EXPECT_FALSE(RbfModel::Fit(s, RbfSettings{}).ok());
  s = FrankeSamples(10);
  s.x[3] = std::nan("");
  EXPECT_FALSE(RbfModel::Fit(s, RbfSettings{}).ok());
  s = FrankeSamples(10);
  RbfSettings bad;
  bad.lambda = -1;
  EXPECT_FALSE(RbfModel::Fit(s, bad).ok());
  bad = RbfSettings{};
  bad.kernel = RbfKernel::kGaussian, bad.shape = 0;
  EXPECT_FALSE(RbfModel::Fit(s, bad).ok());
  EXPECT_FALSE(RbfModel::Fit(RbfSamples{}, RbfSettings{}).ok());
}

// A smooth warp-like field from knots on a 160 x 120 picture.
RbfModel WarpField(RbfKernel kernel, double shape) {
  RbfSamples s;
  s.dims = 2, s.outputs = 2;
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> x(0, 159), y(0, 119), d(-4, 4);
  for (int i = 0; i < 30; ++i) {
    const double px = x(rng), py = y(rng);
    s.x.insert(s.x.end(), {px, py});
    s.y.insert(s.y.end(), {px + d(rng), py + d(rng)});
  }
  RbfSettings settings;
  settings.kernel = kernel, settings.shape = shape;
  settings.polynomial = RbfPolynomial::kLinear;
  auto model = RbfModel::Fit(s, settings);
  EXPECT_TRUE(model.ok()) << model.status().message();
  return *model;
}

TEST(Rbf, GridEvaluationIsExactOrWithinItsBound) {
  for (RbfKernel kernel : {RbfKernel::kThinPlateSpline, RbfKernel::kGaussian, RbfKernel::kPolyharmonic3}) {
    const RbfModel model = WarpField(kernel, 3.0);
    auto exact = EvaluateOnGrid(model, 160, 120, 1);
    ASSERT_TRUE(exact.ok());
    for (int y = 0; y < 120; y += 7)
      for (int x = 0; x < 160; x += 5) {
        const double p[2] = {double(x), double(y)};
        double v[2];
        model.Evaluate(p, v);
        EXPECT_NEAR(exact->values[(y * 160 + x) * 2], v[0], 1e-3);
        EXPECT_NEAR(exact->values[(y * 160 + x) * 2 + 1], v[1], 1e-3);
      }
    for (int step : {4, 8, 16}) {
      auto lattice = EvaluateOnGrid(model, 160, 120, step);
      ASSERT_TRUE(lattice.ok());
      double worst = 0;
      for (size_t i = 0; i < exact->values.size(); ++i)
        worst = std::max(worst, double(std::abs(lattice->values[i] - exact->values[i])));
      EXPECT_LE(worst, lattice->error_bound + 2e-3) << "kernel " << int(kernel) << " step " << step;
      std::printf("  kernel %d step %2d: worst %.4f, bound %.4f\n", int(kernel), step, worst, lattice->error_bound);
      EXPECT_TRUE(std::isfinite(lattice->error_bound));
    }
  }
  EXPECT_FALSE(EvaluateOnGrid(WarpField(RbfKernel::kThinPlateSpline, 1), 0, 10, 1).ok());
}

TEST(Rbf, GridBoundHoldsForOneRowAndOneColumn) {
  // A single lattice line is still interpolated along it (found in review:
  // the bound came out 0 there).
  const RbfModel model = WarpField(RbfKernel::kGaussian, 3.0);
  for (auto [w, h] : {std::pair<int, int>{160, 1}, std::pair<int, int>{1, 120}}) {
    auto exact = EvaluateOnGrid(model, w, h, 1);
    auto lattice = EvaluateOnGrid(model, w, h, 16);
    ASSERT_TRUE(exact.ok() && lattice.ok());
    double worst = 0;
    for (size_t i = 0; i < exact->values.size(); ++i)
      worst = std::max(worst, double(std::abs(lattice->values[i] - exact->values[i])));
    EXPECT_GT(worst, 0.0);
    EXPECT_LE(worst, lattice->error_bound + 2e-3) << w << "x" << h;
  }
}

TEST(Rbf, GridOfTerabytesIsRefused) {
  // 16384 x 16384 pixels of 4096 outputs is 4.4 TB of floats: it used to be
  // allocated (std::bad_alloc out of the call) instead of refused.
  RbfSamples s;
  s.dims = 2, s.outputs = kMaxRbfOutputs;
  for (const auto& [x, y] : {std::pair<double, double>{0, 0}, {1, 0}, {0, 1}, {1, 1}, {0.5, 0.3}}) {
    s.x.insert(s.x.end(), {x, y});
    for (int o = 0; o < s.outputs; ++o) s.y.push_back(x * o - y);
  }
  auto model = RbfModel::Fit(s, RbfSettings{});
  ASSERT_TRUE(model.ok()) << model.status().message();
  Result<RbfGrid> grid = InvalidArgument("not run");
  EXPECT_NO_THROW(grid = EvaluateOnGrid(*model, 16384, 16384, 1024));
  EXPECT_EQ(grid.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NO_THROW(grid = EvaluateOnGrid(*model, 16384, 16384, 1));
  EXPECT_EQ(grid.status().code(), StatusCode::kInvalidArgument);
  // The same model on a small grid is fine.
  grid = EvaluateOnGrid(*model, 8, 4, 1);
  ASSERT_TRUE(grid.ok()) << grid.status().message();
  EXPECT_EQ(grid->values.size(), size_t(8) * 4 * kMaxRbfOutputs);
}

TEST(Rbf, EmptyModelsEvaluateToNothing) {
  const RbfModel rbf;
  const HyperBfModel hyper;
  double x[2] = {1, 2}, out[2] = {7, 7};
  rbf.Evaluate(x, out);
  hyper.Evaluate(x, out);
  EXPECT_EQ(out[0], 7);
  EXPECT_TRUE(std::isnan(hyper.ErrorAndGradient(FrankeSamples(5), nullptr)));
}

// Anisotropic target: fast along x1, slow along x2. HyperBF should learn it.
RbfSamples Anisotropic(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  RbfSamples s;
  s.dims = 2, s.outputs = 1;
  for (int i = 0; i < n; ++i) {
    const double a = u(rng), b = u(rng);
    s.x.insert(s.x.end(), {a, b});
    s.y.push_back(std::exp(-std::pow(3 * (a - 0.2), 2) - std::pow(0.8 * (b + 0.1), 2)) + 0.3 * std::sin(2 * a));
  }
  return s;
}

TEST(HyperBf, AnalyticGradientMatchesFiniteDifferences) {
  const RbfSamples s = Anisotropic(40, 1);
  for (HyperBfMetric metric : {HyperBfMetric::kDiagonal, HyperBfMetric::kFull}) {
    for (RbfKernel kernel : {RbfKernel::kGaussian, RbfKernel::kMultiquadric, RbfKernel::kThinPlateSpline}) {
      HyperBfSettings settings;
      settings.centres = 6, settings.metric = metric, settings.kernel = kernel;
      settings.polynomial = RbfPolynomial::kLinear;
      auto model = HyperBfModel::Initial(s, settings);
      ASSERT_TRUE(model.ok()) << model.status().message();
      std::vector<double> p = model->Parameters();
      for (double& v : p) v += 0.01;  // off the least-squares optimum, so every gradient is non-zero
      model->SetParameters(p);
      std::vector<double> grad;
      model->ErrorAndGradient(s, &grad);
      ASSERT_EQ(grad.size(), p.size());
      for (size_t k = 0; k < p.size(); ++k) {
        const double h = 1e-6;
        std::vector<double> q = p;
        q[k] = p[k] + h;
        model->SetParameters(q);
        const double up = model->ErrorAndGradient(s, nullptr);
        q[k] = p[k] - h;
        model->SetParameters(q);
        const double down = model->ErrorAndGradient(s, nullptr);
        EXPECT_NEAR(grad[k], (up - down) / (2 * h), 1e-5 * (1 + std::abs(grad[k]))) << "parameter " << k;
      }
    }
  }
}

double HeldOutError(const HyperBfModel& m) { return m.MeanSquaredError(Anisotropic(400, 99)); }

TEST(HyperBf, BothMethodsLowerTheErrorAndBeatPlainRbfOnHeldOutData) {
  const RbfSamples train = Anisotropic(150, 2);
  HyperBfSettings settings;
  settings.centres = 6;
  settings.shape = 1.0;
  settings.iterations = 600;
  // The plain network: the same centres, coefficients by least squares, and
  // the best of a ladder of widths, picked on the held-out set itself (a
  // generous baseline).
  double plain_train = 0, plain_held = 1e300;
  for (double shape : {0.5, 1.0, 2.0, 4.0}) {
    HyperBfSettings plain_settings = settings;
    plain_settings.shape = shape;
    auto plain = HyperBfModel::Initial(train, plain_settings);
    ASSERT_TRUE(plain.ok());
    if (HeldOutError(*plain) < plain_held) plain_held = HeldOutError(*plain), plain_train = plain->MeanSquaredError(train);
  }
  for (HyperBfMethod method : {HyperBfMethod::kSteepestDescent, HyperBfMethod::kRandomChange}) {
    HyperBfTrace trace;
    auto trained = HyperBfModel::Train(train, settings, method, &trace);
    ASSERT_TRUE(trained.ok()) << trained.status().message();
    ASSERT_GE(trace.error.size(), 2u);
    if (method == HyperBfMethod::kSteepestDescent) {
      for (size_t i = 1; i < trace.error.size(); ++i) EXPECT_LE(trace.error[i], trace.error[i - 1]);
    }
    const double train_error = trained->MeanSquaredError(train), held = HeldOutError(*trained);
    std::printf("  %s: train MSE %.2e -> %.2e, held-out %.2e -> %.2e, rises kept %d\n",
                method == HyperBfMethod::kSteepestDescent ? "steepest descent" : "random change", plain_train,
                train_error, plain_held, held, trace.accepted_rises);
    EXPECT_LT(train_error, 0.5 * plain_train);
    EXPECT_LT(held, 0.5 * plain_held);
  }
}

TEST(HyperBf, RandomChangeRepeatsWithTheSameSeed) {
  const RbfSamples train = Anisotropic(80, 4);
  HyperBfSettings settings;
  settings.centres = 5, settings.iterations = 200, settings.seed = 77;
  auto a = HyperBfModel::Train(train, settings, HyperBfMethod::kRandomChange);
  auto b = HyperBfModel::Train(train, settings, HyperBfMethod::kRandomChange);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->Parameters(), b->Parameters());
  settings.seed = 78;
  auto c = HyperBfModel::Train(train, settings, HyperBfMethod::kRandomChange);
  EXPECT_NE(a->Parameters(), c->Parameters());
}

TEST(HyperBf, RejectsBadSettings) {
  const RbfSamples train = Anisotropic(20, 4);
  HyperBfSettings settings;
  settings.centres = 21;
  EXPECT_FALSE(HyperBfModel::Train(train, settings, HyperBfMethod::kSteepestDescent).ok());
  settings.centres = 4, settings.step = -1;
  EXPECT_FALSE(HyperBfModel::Train(train, settings, HyperBfMethod::kSteepestDescent).ok());
}

}  // namespace
}  // namespace knotcast
