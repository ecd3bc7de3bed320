// BD-rate against published worked values and against its own invariants;
// the interpolant's closed-form integral against numerical integration.
#include "bd_rate.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace knotcast::demo {
namespace {

// JCTVC-E137's two curve pairs (kbit/s, PSNR dB), with the BD-rates that
// Netflix's VMAF tools (validated against JCTVC-E137's spreadsheet) give:
// -0.465215 % and -1.877982 %.
const std::vector<RdPoint> kE137AnchorA = {
    {108048.8736, 43.6471}, {61279.976, 40.3953}, {33905.6656, 37.247}, {18883.6928, 34.2911}};
const std::vector<RdPoint> kE137TestA = {
    {108061.2784, 43.6768}, {61299.9936, 40.4232}, {33928.7472, 37.2761}, {18910.912, 34.3147}};
const std::vector<RdPoint> kE137AnchorB = {
    {40433.8848, 37.5761}, {7622.7456, 35.3756}, {2394.488, 33.8977}, {1017.6184, 32.0603}};
const std::vector<RdPoint> kE137TestB = {
    {40370.12, 37.5982}, {7587.0024, 35.4025}, {2390.0944, 33.9194}, {1017.0984, 32.0822}};

TEST(BdRateTest, MatchesPublishedWorkedValues) {
  auto a = BdRate(kE137AnchorA, kE137TestA);
  ASSERT_TRUE(a.ok()) << a.status().message();
  EXPECT_NEAR(a.value(), -0.465215420752807, 1e-5);
  auto b = BdRate(kE137AnchorB, kE137TestB);
  ASSERT_TRUE(b.ok()) << b.status().message();
  EXPECT_NEAR(b.value(), -1.8779823450567612, 1e-5);
  std::printf("BD-rate %.6f %% and %.6f %% (published -0.465215 and -1.877982)\n", a.value(), b.value());
}

TEST(BdRateTest, AScaledCurveCostsItsScale) {
  std::vector<RdPoint> dearer = kE137AnchorB;
  for (RdPoint& p : dearer) p.rate *= 1.25;
  EXPECT_NEAR(BdRate(kE137AnchorB, dearer).value(), 25.0, 1e-9);
  EXPECT_NEAR(BdRate(dearer, kE137AnchorB).value(), -20.0, 1e-9);
  EXPECT_NEAR(BdRate(kE137AnchorA, kE137AnchorA).value(), 0.0, 1e-12);
  EXPECT_LT(BdRate(kE137AnchorA, kE137TestA).value(), 0);
  EXPECT_GT(BdRate(kE137TestA, kE137AnchorA).value(), 0);
}

TEST(BdRateTest, QualityGapOfAShiftedCurveIsTheShift) {
  std::vector<RdPoint> better = kE137AnchorA;
  for (RdPoint& p : better) p.quality += 0.5;
  EXPECT_NEAR(BdQuality(kE137AnchorA, better).value(), 0.5, 1e-9);
}

TEST(BdRateTest, BadCurvesAreRefused) {
  EXPECT_FALSE(BdRate({{10, 0.9}}, kE137TestA).ok());
  std::vector<RdPoint> far = kE137TestA;
  for (RdPoint& p : far) p.quality += 40;
  EXPECT_FALSE(BdRate(kE137AnchorA, far).ok()) << "no overlap";
  std::vector<RdPoint> bad = kE137TestA;
  bad[1].rate = std::nan("");
  EXPECT_FALSE(BdRate(kE137AnchorA, bad).ok());
  bad[1].rate = -3;
  EXPECT_FALSE(BdRate(kE137AnchorA, bad).ok());
  EXPECT_FALSE(RateAtQuality(kE137AnchorA, 50.0).ok()) << "beyond the curve";
}

TEST(BdRateTest, ParetoFrontDropsBeatenPoints) {
  // A codec that saturates: its last point costs more and looks no better.
  const std::vector<RdPoint> front = ParetoFront({{8, 0.90}, {4, 0.85}, {10, 0.899}, {6, 0.85}, {2, 0.80}});
  ASSERT_EQ(front.size(), 3u);
  EXPECT_EQ(front[0].rate, 2);
  EXPECT_EQ(front[1].rate, 4);
  EXPECT_EQ(front[2].rate, 8);
}

TEST(BdRateTest, RateAtQualityIsExactOnALogLinearCurve) {
  // log10(rate) = 10 q - 8: a line is its own cubic Hermite interpolant.
  std::vector<RdPoint> c;
  for (double q : {0.80, 0.84, 0.87, 0.93}) c.push_back({std::pow(10.0, 10 * q - 8), q});
  EXPECT_NEAR(RateAtQuality(c, 0.9).value(), std::pow(10.0, 1.0), 1e-9);
}

TEST(PchipTest, IntegralMatchesNumericalIntegration) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0.1, 2.0);
  for (int trial = 0; trial < 50; ++trial) {
    std::vector<double> x{0}, y{u(rng)};
    for (int i = 1; i < 6; ++i) x.push_back(x.back() + u(rng)), y.push_back(y.back() + (trial % 2 ? u(rng) : u(rng) - 1.0));
    auto p = Pchip::Fit(x, y);
    ASSERT_TRUE(p.ok());
    const double a = x.front() + 0.3, b = x.back() - 0.2;
    // Composite Simpson's rule, fine enough to be exact to 1e-9 on cubics.
    const int n = 20000;
    const double h = (b - a) / n;
    double s = p.value()(a) + p.value()(b);
    for (int i = 1; i < n; ++i) s += (i % 2 ? 4 : 2) * p.value()(a + i * h);
    EXPECT_NEAR(p->Integral(a, b), s * h / 3, 1e-7);
  }
}

TEST(PchipTest, MonotoneDataStayMonotoneAndKnotsAreHit) {
  const std::vector<double> x = {0, 1, 1.2, 3, 7}, y = {0, 0.1, 2.0, 2.05, 9};
  auto p = Pchip::Fit(x, y);
  ASSERT_TRUE(p.ok());
  for (size_t i = 0; i < x.size(); ++i) EXPECT_NEAR(p.value()(x[i]), y[i], 1e-12);
  double last = p.value()(0);
  for (double v = 0; v <= 7; v += 0.001) {
    const double now = p.value()(v);
    EXPECT_GE(now, last - 1e-12) << "at " << v;
    last = now;
  }
  EXPECT_FALSE(Pchip::Fit({0, 1, 1}, {0, 1, 2}).ok()) << "x must rise";
}

}  // namespace
}  // namespace knotcast::demo
