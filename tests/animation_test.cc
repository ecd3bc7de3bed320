// Animation from examples: knot maps, warping views, in-betweening,
// parallel deformation, and the benchmarks' figures where the truth is known.
#include "knotcast/animation.h"

#include <cmath>
#include <filesystem>
#include <random>
#include <type_traits>

#include <gtest/gtest.h>

#include "animation_suite.h"
#include "synthetic_clip.h"
#include "wire_models.h"

namespace knotcast {
namespace {

double MaxDistance(const std::vector<Knot>& a, const std::vector<Knot>& b) {
  double m = 0;
  for (size_t i = 0; i < a.size(); ++i) m = std::max(m, double(std::hypot(a[i].x - b[i].x, a[i].y - b[i].y)));
  return m;
}

// A smooth colour texture with detail at several scales.
Image Texture(int w, int h, uint32_t seed) {
  Image im(w, h);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ph(0, 6.283);
  const double p1 = ph(rng), p2 = ph(rng), p3 = ph(rng);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c)
        im.row(y)[x * 3 + c] = uint8_t(128 + 50 * std::sin(x * 0.11 + p1 + c) * std::cos(y * 0.07 + p2) +
                                       40 * std::sin((x + y) * 0.23 + p3 + 2 * c));
  return im;
}

std::vector<Knot> Grid(int w, int h, int n) {
  std::vector<Knot> k;
  for (int j = 1; j <= n; ++j)
    for (int i = 1; i <= n; ++i) k.push_back({float(w * i / (n + 1.0)), float(h * j / (n + 1.0))});
  return k;
}

double MeanAbsDiff(const Image& a, const Image& b, int x0, int y0, int x1, int y1) {
  double s = 0;
  size_t n = 0;
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x)
      for (int c = 0; c < 3; ++c) s += std::abs(int(a.row(y)[x * 3 + c]) - int(b.row(y)[x * 3 + c])), ++n;
  return s / double(n);
}

TEST(KnotMapTest, InterpolatesTheExamplesAndReproducesLinearMotion) {
  // Knots moving on straight lines in a 2-D parameter space: the linear term
  // reproduces them everywhere, whatever the kernel.
  KnotExamples ex;
  ex.dims = 2;
  auto truth = [](double a, double b) {
    return std::vector<Knot>{{float(10 + 3 * a - b), float(20 + 2 * b)}, {float(50 - a), float(7 + a + b)}};
  };
  for (auto [a, b] : std::vector<std::pair<double, double>>{{0, 0}, {4, 0}, {0, 4}, {4, 4}, {2, 1}}) {
    ex.params.push_back(a), ex.params.push_back(b);
    ex.knots.push_back(truth(a, b));
  }
  for (RbfKernel kernel : {RbfKernel::kGaussian, RbfKernel::kMultiquadric, RbfKernel::kThinPlateSpline,
                           RbfKernel::kPolyharmonic3}) {
    KnotMapSettings s;
    s.kernel = kernel;
    auto map = KnotMap::Learn(ex, s);
    ASSERT_TRUE(map.ok()) << map.status().message();
    for (size_t i = 0; i < ex.count(); ++i)
      EXPECT_LT(MaxDistance(map->Evaluate({ex.params[2 * i], ex.params[2 * i + 1]}), ex.knots[i]), 1e-3);
    EXPECT_LT(MaxDistance(map->Evaluate({1.3, 2.9}), truth(1.3, 2.9)), 1e-3) << int(kernel);
  }
}

TEST(KnotMapTest, RefusesBadExamples) {
  KnotExamples ex;
  ex.dims = 1;
  ex.params = {0, 1};
  ex.knots = {{{0, 0}, {1, 1}}, {{0, 0}}};
  EXPECT_FALSE(KnotMap::Learn(ex, {}).ok());  // different knot counts
  ex.knots = {{{0, 0}}, {{NAN, 0}}};
  EXPECT_FALSE(KnotMap::Learn(ex, {}).ok());
  ex.knots = {{{0, 0}}, {{1, 0}}};
  ex.params = {0};
  EXPECT_FALSE(KnotMap::Learn(ex, {}).ok());  // a parameter short
  ex.params = {0, 0};
  EXPECT_FALSE(KnotMap::Learn(ex, {}).ok());  // two examples in one place
  ex.params = {0, 1};
  EXPECT_TRUE(KnotMap::Learn(ex, {}).ok());
}

TEST(WarpViewTest, KnotsWhereTheViewHasThemGiveTheView) {
  const KnotView view{Texture(96, 64, 1), Grid(96, 64, 4)};
  for (WarpMethod m : {WarpMethod::kMesh, WarpMethod::kThinPlateSpline}) {
    auto same = WarpView(view, view.knots, m);
    ASSERT_TRUE(same.ok());
    EXPECT_LT(MeanAbsDiff(*same, view.image, 0, 0, 96, 64), 0.05);
  }
}

TEST(WarpViewTest, MovedKnotsMoveThePictureBetweenThem) {
  // Every knot 3 pixels right: inside the knots' hull the picture is the view
  // moved 3 pixels right (the rim stays, so only the middle is compared).
  const KnotView view{Texture(120, 90, 2), Grid(120, 90, 5)};
  std::vector<Knot> moved = view.knots;
  for (Knot& k : moved) k.x += 3;
  auto out = WarpView(view, moved, WarpMethod::kMesh);
  ASSERT_TRUE(out.ok());
  Image expect = view.image;
  for (int y = 0; y < 90; ++y)
    for (int x = 3; x < 120; ++x)
      for (int c = 0; c < 3; ++c) expect.row(y)[x * 3 + c] = view.image.row(y)[(x - 3) * 3 + c];
  EXPECT_LT(MeanAbsDiff(*out, expect, 25, 20, 98, 72), 0.6);
  EXPECT_GT(MeanAbsDiff(view.image, expect, 25, 20, 98, 72), 5.0);  // the shift is visible
}

TEST(WarpViewTest, RefusesMismatchedKnots) {
  const KnotView view{Texture(64, 48, 3), Grid(64, 48, 3)};
  EXPECT_FALSE(WarpView(view, Grid(64, 48, 2), WarpMethod::kMesh).ok());
  std::vector<Knot> bad = view.knots;
  bad[0].x = INFINITY;
  EXPECT_FALSE(WarpView(view, bad, WarpMethod::kMesh).ok());
  EXPECT_FALSE(BlendViews({&view}, {0.0}, view.knots, WarpMethod::kMesh).ok());
  EXPECT_FALSE(BlendViews({&view}, {-1.0}, view.knots, WarpMethod::kMesh).ok());
}

TEST(WarpViewTest, BlendRefusesAMalformedViewBeforeAllocating) {
  // The blend's buffer used to be sized from the first view before any view
  // was checked: a negative width threw std::length_error, a huge one bad_alloc.
  const KnotView good{Texture(64, 48, 3), Grid(64, 48, 3)};
  KnotView negative = good, huge = good, short_pixels = good;
  negative.image.width = -5;
  huge.image.width = huge.image.height = 1 << 20;  // 12 TB of floats
  short_pixels.image.pixels.resize(10);
  for (const KnotView* bad : {&negative, &huge, &short_pixels}) {
    Result<Image> out = InvalidArgument("not run");
    EXPECT_NO_THROW(out = BlendViews({bad, &good}, {0.5, 0.5}, good.knots, WarpMethod::kMesh));
    EXPECT_EQ(out.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NO_THROW(out = BlendViews({&good, bad}, {1.0, 0.0}, good.knots, WarpMethod::kMesh)) << "weight 0 too";
    EXPECT_EQ(out.status().code(), StatusCode::kInvalidArgument);
  }
  EXPECT_EQ(BlendViews({&good, nullptr}, {0.5, 0.5}, good.knots, WarpMethod::kMesh).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_TRUE(BlendViews({&good, &good}, {0.5, 0.5}, good.knots, WarpMethod::kMesh).ok());
}

TEST(InbetweenerTest, KeysComeBackAtTheirTimesAndMotionIsSmoothBetween) {
  // Knots on a cubic path in time: the natural cubic spline through 6 keys
  // follows it closely between them.
  auto at = [](double t) {
    std::vector<Knot> k = Grid(120, 90, 4);
    for (Knot& q : k) q.x += float(4 * std::sin(t)), q.y += float(2 * t);
    return k;
  };
  std::vector<InbetweenKey> keys;
  for (int i = 0; i < 6; ++i) keys.push_back({i * 0.5, {Texture(120, 90, 10 + i), at(i * 0.5)}});
  auto in = Inbetweener::Create(keys, {}, WarpMethod::kMesh);
  ASSERT_TRUE(in.ok()) << in.status().message();
  for (int i = 0; i < 6; ++i) {
    EXPECT_LT(MaxDistance(in->KnotsAt(i * 0.5), keys[i].view.knots), 1e-3);
    auto f = in->FrameAt(i * 0.5);
    ASSERT_TRUE(f.ok());
    EXPECT_LT(MeanAbsDiff(*f, keys[i].view.image, 0, 0, 120, 90), 0.1);
  }
  for (double t = 0.6; t < 2.4; t += 0.25) EXPECT_LT(MaxDistance(in->KnotsAt(t), at(t)), 0.05) << t;
  // Half-way, the picture is the two keys' cross-fade (both warped).
  auto mid = in->FrameAt(0.25);
  ASSERT_TRUE(mid.ok());
  EXPECT_GT(MeanAbsDiff(*mid, keys[0].view.image, 20, 20, 100, 70), 3.0);
  EXPECT_GT(MeanAbsDiff(*mid, keys[1].view.image, 20, 20, 100, 70), 3.0);
}

TEST(InbetweenerTest, RefusesBadKeys) {
  const KnotView v{Texture(64, 48, 4), Grid(64, 48, 2)};
  EXPECT_FALSE(Inbetweener::Create({{0, v}}, {}, WarpMethod::kMesh).ok());          // one key
  EXPECT_FALSE(Inbetweener::Create({{0, v}, {0, v}}, {}, WarpMethod::kMesh).ok());  // same time
  const KnotView other{Texture(32, 48, 4), Grid(32, 48, 2)};
  EXPECT_FALSE(Inbetweener::Create({{0, v}, {1, other}}, {}, WarpMethod::kMesh).ok());  // sizes differ
}

TEST(InbetweenerTest, OnlyCreateMakesOne) {
  // A default-constructed one had no keys, and FrameAt read keys_.front() (a crash).
  EXPECT_FALSE(std::is_default_constructible<Inbetweener>::value);
  const KnotView v{Texture(64, 48, 4), Grid(64, 48, 2)};
  auto in = Inbetweener::Create({{0, v}, {1, v}}, {}, WarpMethod::kMesh);
  ASSERT_TRUE(in.ok()) << in.status().message();
  Inbetweener copy = in.value();  // copies are still made from one that Create made
  EXPECT_TRUE(copy.FrameAt(0.5).ok());
}

TEST(ParallelDeformationTest, ParallelModeAddsThePrototypesDisplacement) {
  const std::vector<Knot> R = {{10, 10}, {30, 12}, {20, 40}, {5, 30}}, T = {{100, 50}, {140, 55}, {118, 110}, {90, 90}};
  std::vector<Knot> O = R;
  O[0].x += 2, O[2].y -= 3, O[3].x += 1.5f;
  auto d = ParallelDeformation::Create(R, T, DeformationMode::kParallel);
  ASSERT_TRUE(d.ok());
  auto got = d->Apply(O);
  ASSERT_TRUE(got.ok());
  // Eq. 5 in barycentric coordinates, moved by the barycentre's motion, is R' + (O - R).
  for (size_t i = 0; i < R.size(); ++i) {
    EXPECT_NEAR((*got)[i].x, T[i].x + O[i].x - R[i].x, 1e-4);
    EXPECT_NEAR((*got)[i].y, T[i].y + O[i].y - R[i].y, 1e-4);
  }
}

TEST(ParallelDeformationTest, ScaleModulatedModeZoomsTheTargetAndScalesTheMotion) {
  const std::vector<Knot> R = {{10, 10}, {30, 12}, {20, 40}, {5, 30}};
  Knot c;
  const std::vector<Knot> Rb = BarycentricKnots(R, &c);
  // A target half the prototype's size: it moves by half the prototype's motion.
  std::vector<Knot> T;
  for (const Knot& k : Rb) T.push_back({200 + 0.5f * k.x, 100 + 0.5f * k.y});
  auto d = ParallelDeformation::Create(R, T, DeformationMode::kScaleModulated);
  ASSERT_TRUE(d.ok());
  EXPECT_NEAR(d->size_ratio(), 0.5, 1e-6);
  std::vector<Knot> O = R;
  O[1].x += 4, O[2].y += 6;
  auto got = d->Apply(O);
  ASSERT_TRUE(got.ok());
  for (size_t i = 0; i < R.size(); ++i) {
    EXPECT_NEAR((*got)[i].x, T[i].x + 0.5 * (O[i].x - R[i].x), 1e-3);
    EXPECT_NEAR((*got)[i].y, T[i].y + 0.5 * (O[i].y - R[i].y), 1e-3);
  }
  // A prototype coming 20 % closer: a target of another shape grows by 20 %
  // about its barycentre and keeps its shape.
  const std::vector<Knot> other = {{0, 0}, {50, 0}, {50, 20}, {0, 20}};
  auto d2 = ParallelDeformation::Create(R, other, DeformationMode::kScaleModulated);
  ASSERT_TRUE(d2.ok());
  std::vector<Knot> zoom;
  for (const Knot& k : Rb) zoom.push_back({c.x + 1.2f * k.x, c.y + 1.2f * k.y});
  auto z = d2->Apply(zoom);
  ASSERT_TRUE(z.ok());
  Knot oc;
  const std::vector<Knot> ob = BarycentricKnots(other, &oc);
  for (size_t i = 0; i < other.size(); ++i) {
    EXPECT_NEAR((*z)[i].x, oc.x + 1.2 * ob[i].x, 1e-3);
    EXPECT_NEAR((*z)[i].y, oc.y + 1.2 * ob[i].y, 1e-3);
  }
}

TEST(ParallelDeformationTest, RefusesMismatchedOrDegenerateReferences) {
  const std::vector<Knot> R = {{10, 10}, {30, 12}, {20, 40}};
  EXPECT_FALSE(ParallelDeformation::Create(R, {{1, 1}, {2, 2}}, DeformationMode::kParallel).ok());
  EXPECT_FALSE(ParallelDeformation::Create(R, {{1, 1}, {1, 1}, {1, 1}}, DeformationMode::kParallel).ok());
  auto d = ParallelDeformation::Create(R, R, DeformationMode::kParallel);
  ASSERT_TRUE(d.ok());
  EXPECT_FALSE(d->Apply({{1, 1}}).ok());
}

// ---------------------------------------------------------------------------
// The benchmarks' figures.

TEST(AnimationFiguresTest, MultiDHeadWithinOnePercentForPlainRbf) {
  auto rows = demo::RunMultiD();
  ASSERT_TRUE(rows.ok()) << rows.status().message();
  int checked = 0;
  for (const auto& r : *rows)
    if (r.network == "rbf") {
      EXPECT_LT(r.mean_error_pct, 1.0) << r.kernel;
      ++checked;
    }
  EXPECT_EQ(checked, 5);
  // The examples themselves are reproduced: the error is all generalisation.
  KnotExamples ex;
  ex.dims = 2;
  for (auto [r, e] : demo::HeadExampleParams()) ex.params.insert(ex.params.end(), {r, e}), ex.knots.push_back(demo::HeadKnots(r, e));
  auto map = KnotMap::Learn(ex, {});
  ASSERT_TRUE(map.ok());
  EXPECT_LT(MaxDistance(map->Evaluate({60, 1}), demo::HeadKnots(60, 1)), 1e-3);
  EXPECT_GT(MaxDistance(demo::HeadKnots(30, 0), demo::HeadKnots(30, 1)), 10.0);  // expression moves knots
}

TEST(AnimationFiguresTest, InbetweenedKnotsFollowTheTrackedOnes) {
  const std::string dir = ::testing::TempDir() + "/inbetween_figures";
  std::filesystem::create_directories(dir);
  demo::ClipConfig cc;
  cc.frames = 41;
  const demo::SyntheticClip clip(cc);
  ASSERT_TRUE(clip.WriteVideo(dir + "/clip.y4m").ok());
  auto r = demo::RunInbetween(dir + "/clip.y4m", 4, 0, dir, {});
  ASSERT_TRUE(r.ok()) << r.status().message();
  EXPECT_EQ(r->inbetweens, 30u);
  EXPECT_LT(r->median_error_px, 1.0);
  EXPECT_GT(r->ssim, r->ssim_hold);  // in-betweening beats showing the last key
  std::filesystem::remove_all(dir);
}

TEST(AnimationFiguresTest, NaivePixelsAreDarkAndBlurredKnotsAreNot) {
  auto rows = demo::RunNaivePixels(40, "");
  ASSERT_TRUE(rows.ok()) << rows.status().message();
  auto find = [&](const std::string& net, const std::string& learned) {
    for (const auto& r : *rows)
      if (r.network == net && r.learned == learned) return r;
    ADD_FAILURE() << net << " " << learned;
    return demo::NaivePixelRow{};
  };
  EXPECT_LT(find("gaussian sigma 0.15", "pixels").brightness, 0.1);  // no generalisation: dark
  for (const char* net : {"gaussian sigma 0.40", "gaussian sigma 1.00", "multiquadric"}) {
    EXPECT_GT(find(net, "knots").ssim, find(net, "pixels").ssim + 0.05) << net;
    EXPECT_LT(find(net, "knots").ghost_share, find(net, "pixels").ghost_share) << net;
  }
}

TEST(AnimationFiguresTest, RetargetingOnSyntheticTruth) {
  auto acc = demo::RunRetargetAccuracy("/usr/share/doc/opencv-doc/examples/data/Megamind.avi");
  ASSERT_TRUE(acc.ok()) << acc.status().message();
  EXPECT_LT(acc->match_median_px, acc->match_similarity_median_px);  // the flow refines the similarity
  EXPECT_LT(acc->match_median_px, 0.02 * acc->face_width_px);
  for (const auto& r : acc->rows) {
    if (r.mode == "scale-modulated") {
      EXPECT_LT(r.median_error_pct, 1.0) << r.correspondence;
    }
  }
}

}  // namespace
}  // namespace knotcast
