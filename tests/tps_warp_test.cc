// The thin-plate-spline warp (lattice field, fixed-point spans) against its
// reference (the spline exactly at every pixel, double-precision sampling).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include "knotcast/rbf.h"
#include "mesh.h"
#include "warp.h"

namespace knotcast {
namespace {

Image TexturedPicture(int w, int h, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> f(0.05, 0.5), ph(0, 6.283);
  Image img(w, h);
  for (int c = 0; c < 3; ++c) {
    const double fx1 = f(rng), fy1 = f(rng), fx2 = f(rng) / 3, fy2 = f(rng) / 3, p1 = ph(rng), p2 = ph(rng);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        img.row(y)[3 * x + c] = static_cast<uint8_t>(
            std::lround(127.5 + 70 * std::sin(fx1 * x + fy1 * y + p1) + 55 * std::sin(fx2 * x - fy2 * y + p2)));
  }
  return img;
}

struct Knots {
  std::vector<Knot> view, now;
};

// Border knots that stay put and `interior` knots moved by a smooth field of
// up to `amplitude` pixels, plus `jitter` pixels of independent noise: a head
// turning, with tracking noise.
Knots TalkingHeadKnots(int w, int h, int interior, double amplitude, double jitter, uint32_t seed) {
  std::mt19937 rng(seed);
  Knots k;
  for (int i = 0; i <= 4; ++i) {
    const float fx = float((w - 1) * i / 4.0), fy = float((h - 1) * i / 4.0);
    k.view.push_back({fx, 0.f}), k.view.push_back({fx, float(h - 1)});
    if (i > 0 && i < 4) k.view.push_back({0.f, fy}), k.view.push_back({float(w - 1), fy});
  }
  k.now = k.view;
  std::uniform_real_distribution<double> ux(0.15 * w, 0.85 * w), uy(0.15 * h, 0.85 * h), noise(-jitter, jitter);
  for (int i = 0; i < interior; ++i) {
    const double x = ux(rng), y = uy(rng);
    k.view.push_back({float(x), float(y)});
    const double dx = amplitude * std::sin(3.0 * x / w + 1.0) * std::cos(2.0 * y / h);
    const double dy = 0.7 * amplitude * std::cos(2.5 * x / w) * std::sin(3.0 * y / h + 0.5);
    k.now.push_back({float(x + dx + noise(rng)), float(y + dy + noise(rng))});
  }
  return k;
}

struct Difference {
  double mean = 0;
  int max = 0;
  double over2 = 0;  // share of pixel channels more than 2 levels apart
};

Difference Compare(const Image& a, const Image& b) {
  Difference d;
  size_t over = 0;
  for (size_t i = 0; i < a.pixels.size(); ++i) {
    const int e = std::abs(int(a.pixels[i]) - int(b.pixels[i]));
    d.mean += e, d.max = std::max(d.max, e), over += e > 2;
  }
  d.mean /= double(a.pixels.size());
  d.over2 = double(over) / a.pixels.size();
  return d;
}

TEST(TpsWarp, LatticeNodesHoldTheExactSpline) {
  const int w = 320, h = 240;
  const Knots k = TalkingHeadKnots(w, h, 48, 6, 1.0, 1);
  TpsField field;
  ASSERT_TRUE(ComputeTpsField(k.view, k.now, w, h, TpsLatticeStep(w, h, k.view.size()), &field));
  RbfSamples s;
  s.dims = 2, s.outputs = 2;
  for (size_t i = 0; i < k.view.size(); ++i) {
    s.x.insert(s.x.end(), {double(k.now[i].x), double(k.now[i].y)});
    s.y.insert(s.y.end(), {double(k.view[i].x), double(k.view[i].y)});
  }
  RbfSettings settings;
  settings.lambda = kTpsSmoothing;
  auto model = RbfModel::Fit(s, settings);
  ASSERT_TRUE(model.ok());
  double worst = 0;
  for (size_t j = 0; j < field.ys.size(); ++j)
    for (size_t i = 0; i < field.xs.size(); ++i) {
      const double p[2] = {double(field.xs[i]), double(field.ys[j])};
      double want[2];
      model->Evaluate(p, want);
      worst = std::max(worst, std::abs(field.sx[j * field.xs.size() + i] - want[0]));
      worst = std::max(worst, std::abs(field.sy[j * field.xs.size() + i] - want[1]));
    }
  EXPECT_LT(worst, 2e-3) << "pixels";
}

TEST(TpsWarp, LatticeStepFollowsTheKnotSpacing) {
  EXPECT_EQ(TpsLatticeStep(240, 176, 64), 4);
  EXPECT_EQ(TpsLatticeStep(720, 528, 112), 8);
  EXPECT_EQ(TpsLatticeStep(1280, 720, 116), 16);
  EXPECT_EQ(TpsLatticeStep(1920, 1080, 20), 16);
  EXPECT_EQ(TpsLatticeStep(64, 48, 1000), 4);
}

TEST(TpsWarp, MatchesTheExactPerPixelSpline) {
  struct Size {
    int w, h, knots;
    double amplitude;
  };
  // Odd sizes, a call's 240 x 176, and 1280 x 720 with 100 knots (lattice 16).
  const Size sizes[] = {{257, 181, 48, 8}, {274, 186, 48, 8}, {291, 191, 48, 8}, {1280, 720, 100, 30}};
  for (uint32_t seed = 0; seed < 4; ++seed) {
    for (double jitter : {0.0, 0.5, 1.0}) {
      const int w = sizes[seed].w, h = sizes[seed].h;
      const Image view = TexturedPicture(w, h, seed);
      const Knots k = TalkingHeadKnots(w, h, sizes[seed].knots, sizes[seed].amplitude, jitter, seed);
      Image fast(w, h), ref(w, h);
      ASSERT_TRUE(WarpTps(view, k.view, k.now, &fast));
      ASSERT_TRUE(WarpTpsReference(view, k.view, k.now, &ref));
      const Difference d = Compare(fast, ref);
      std::printf("  %dx%d lattice %d, jitter %.1f: mean %.3f, max %d, >2 levels %.5f\n", w, h,
                  TpsLatticeStep(w, h, k.view.size()), jitter, d.mean, d.max, d.over2);
      // The lattice misses only the spline's sharp bend at a knot that moved
      // against its neighbours (jitter); smooth motion is near exact.
      EXPECT_LT(d.mean, 0.35);
      EXPECT_LT(d.over2, 0.01);
    }
  }
}

TEST(TpsWarp, AffineMotionEqualsTheMeshWarp) {
  // One affine map moves every knot: spline and mesh are both exactly that map.
  const int w = 200, h = 150;
  const Image view = TexturedPicture(w, h, 8);
  std::vector<IntPoint> points = {{0, 0}, {(w - 1) * 8, 0}, {(w - 1) * 8, (h - 1) * 8}, {0, (h - 1) * 8}};
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> ux(8, (w - 2) * 8), uy(8, (h - 2) * 8);
  for (int i = 0; i < 30; ++i) points.push_back({ux(rng), uy(rng)});
  const std::vector<Triangle> tris = Triangulate(points);
  std::vector<Knot> view_knots, now;
  for (const IntPoint& p : points) {
    const float x = p.x / 8.f, y = p.y / 8.f;
    view_knots.push_back({x, y});
    now.push_back({1.01f * x + 0.02f * y + 1.25f, -0.015f * x + 0.99f * y + 0.5f});
  }
  Image tps(w, h), mesh = view;
  ASSERT_TRUE(WarpTps(view, view_knots, now, &tps));
  WarpMesh(view, view_knots, now, tris, &mesh);
  // Compare where the mesh covers (inside the moved hull).
  int worst = 0, wx = 0, wy = 0;
  for (int y = 8; y < h - 8; ++y)
    for (int x = 8; x < w - 8; ++x)
      for (int c = 0; c < 3; ++c) {
        const int e = std::abs(tps.row(y)[3 * x + c] - mesh.row(y)[3 * x + c]);
        if (e > worst) worst = e, wx = x, wy = y;
      }
  std::printf("  worst %d at %d,%d\n", worst, wx, wy);
  EXPECT_LE(worst, 1);
}

TEST(TpsWarp, StillKnotsShowTheViewUnchanged) {
  const int w = 97, h = 61;
  const Image view = TexturedPicture(w, h, 9);
  const Knots k = TalkingHeadKnots(w, h, 12, 0, 0, 9);
  Image out(w, h);
  ASSERT_TRUE(WarpTps(view, k.view, k.view, &out));
  EXPECT_EQ(out.pixels, view.pixels);
}

TEST(TpsWarp, GridRenderEqualsFullRenderOnItsPixels) {
  const int w = 181, h = 133;
  const Image view = TexturedPicture(w, h, 10);
  const Knots k = TalkingHeadKnots(w, h, 30, 5, 1, 10);
  Image full(w, h), sampled(w, h);
  ASSERT_TRUE(WarpTps(view, k.view, k.now, &full));
  for (int grid : {2, 3, 4}) {
    std::fill(sampled.pixels.begin(), sampled.pixels.end(), 0);
    ASSERT_TRUE(WarpTps(view, k.view, k.now, &sampled, grid));
    for (int y = 0; y < h; y += grid)
      for (int x = 0; x < w; x += grid)
        for (int c = 0; c < 3; ++c) ASSERT_EQ(sampled.row(y)[3 * x + c], full.row(y)[3 * x + c]) << x << "," << y;
  }
}

TEST(TpsWarp, NoSplineThroughKnotsOnOneLine) {
  const Image view = TexturedPicture(64, 48, 11);
  std::vector<Knot> line = {{0, 0}, {10, 10}, {20, 20}, {30, 30}};
  Image out = view;
  const std::vector<Knot> moved = {{0, 0}, {11, 10}, {21, 20}, {30, 31}};
  EXPECT_FALSE(WarpTps(view, moved, line, &out));  // the spline's inputs are the destination knots
  EXPECT_EQ(out.pixels, view.pixels);
  EXPECT_FALSE(WarpTps(view, line, {{0, 0}}, &out));
}

}  // namespace
}  // namespace knotcast
