// WarpMesh (the decoder's fixed-point warp) against WarpMeshReference (the
// obvious per-pixel, double-precision one), on random meshes and pictures.
#include "warp.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "mesh.h"

namespace knotcast {
namespace {

constexpr int kSub = 8;  // knots are built from integer points in 1/8 pixel, like the codec's

Image RandomPicture(std::mt19937& rng, int w, int h, bool smooth) {
  Image img(w, h);
  std::uniform_int_distribution<int> u(0, 255);
  if (!smooth) {
    for (uint8_t& v : img.pixels) v = static_cast<uint8_t>(u(rng));
    return img;
  }
  // Sum of a few random plane waves per channel: smooth, every value in range.
  std::uniform_real_distribution<double> f(0.05, 0.6), ph(0, 6.283);
  for (int c = 0; c < 3; ++c) {
    const double fx1 = f(rng), fy1 = f(rng), fx2 = f(rng) / 3, fy2 = f(rng) / 3, p1 = ph(rng), p2 = ph(rng);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        img.row(y)[3 * x + c] =
            static_cast<uint8_t>(std::lround(127.5 + 70 * std::sin(fx1 * x + fy1 * y + p1) + 55 * std::sin(fx2 * x - fy2 * y + p2)));
  }
  return img;
}

struct Mesh {
  std::vector<IntPoint> points;  // 1/8 pixel
  std::vector<Knot> knots;       // pixels
  std::vector<Triangle> tris;
};

// Random integer points with the four frame corners first, triangulated.
Mesh RandomMesh(std::mt19937& rng, int w, int h, int n) {
  Mesh m;
  const int32_t W = (w - 1) * kSub, H = (h - 1) * kSub;
  m.points = {{0, 0}, {W, 0}, {W, H}, {0, H}};
  std::uniform_int_distribution<int32_t> dx(0, W), dy(0, H);
  for (int i = 0; i < n; ++i) m.points.push_back({dx(rng), dy(rng)});
  m.tris = Triangulate(m.points);
  for (const IntPoint& p : m.points) m.knots.push_back(Knot{p.x / float(kSub), p.y / float(kSub)});
  return m;
}

// Destination knots: every knot displaced by up to `amplitude` pixels; with
// `fixed_hull`, knots on the frame edge stay where they are.
std::vector<Knot> Displace(std::mt19937& rng, const Mesh& m, int w, int h, double amplitude, bool fixed_hull) {
  std::uniform_real_distribution<double> d(-amplitude, amplitude);
  std::vector<Knot> out = m.knots;
  for (size_t i = 0; i < out.size(); ++i) {
    const IntPoint p = m.points[i];
    if (fixed_hull && (p.x == 0 || p.y == 0 || p.x == (w - 1) * kSub || p.y == (h - 1) * kSub)) continue;
    out[i].x += static_cast<float>(d(rng));
    out[i].y += static_cast<float>(d(rng));
  }
  return out;
}

bool Folds(const std::vector<Knot>& k, const std::vector<Triangle>& tris) {
  for (const Triangle& t : tris) {
    const double o = (double(k[t.b].x) - k[t.a].x) * (double(k[t.c].y) - k[t.a].y) -
                     (double(k[t.b].y) - k[t.a].y) * (double(k[t.c].x) - k[t.a].x);
    if (!(o > 0)) return true;  // flipped or degenerate
  }
  return false;
}

Image Filled(int w, int h, uint8_t v) {
  Image img(w, h);
  std::fill(img.pixels.begin(), img.pixels.end(), v);
  return img;
}

// Warps into pictures prefilled with 0 and with 255: a pixel is covered iff
// both agree (any covered value is the same in both).
struct Warped {
  Image zero, full;
  bool covered(int x, int y) const {
    const uint8_t* a = zero.row(y) + 3 * x;
    const uint8_t* b = full.row(y) + 3 * x;
    return a[0] == b[0] && a[1] == b[1] && a[2] == b[2];
  }
};

void Fast(const Image& src, const std::vector<Knot>& sk, const std::vector<Knot>& dk, const std::vector<Triangle>& tris,
          Image* dst) {
  WarpMesh(src, sk, dk, tris, dst);
}
void Reference(const Image& src, const std::vector<Knot>& sk, const std::vector<Knot>& dk,
               const std::vector<Triangle>& tris, Image* dst) {
  WarpMeshReference(src, sk, dk, tris, dst);
}

template <typename WarpFn>
Warped WarpBoth(WarpFn warp, const Image& src, const std::vector<Knot>& sk, const std::vector<Knot>& dk,
           const std::vector<Triangle>& tris) {
  Warped r{Filled(src.width, src.height, 0), Filled(src.width, src.height, 255)};
  warp(src, sk, dk, tris, &r.zero);
  warp(src, sk, dk, tris, &r.full);
  return r;
}

struct Comparison {
  int max_diff = 0;
  size_t samples = 0, identical = 0, off_by_one = 0, covered = 0, coverage_mismatch = 0;
};

Comparison Compare(const Warped& fast, const Warped& ref) {
  Comparison c;
  const int w = fast.zero.width, h = fast.zero.height;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const bool fc = fast.covered(x, y), rc = ref.covered(x, y);
      if (fc != rc) {
        ++c.coverage_mismatch;
        continue;
      }
      if (!fc) continue;
      ++c.covered;
      for (int ch = 0; ch < 3; ++ch) {
        const int d = std::abs(fast.zero.row(y)[3 * x + ch] - ref.zero.row(y)[3 * x + ch]);
        c.max_diff = std::max(c.max_diff, d);
        c.identical += d == 0;
        c.off_by_one += d == 1;
        ++c.samples;
      }
    }
  }
  return c;
}

struct Case {
  int w, h;
  bool smooth;
  double amplitude;
  bool fixed_hull;
};

void CheckAgainstReference(const Case& cs, int trials, uint32_t seed, double min_identical) {
  std::mt19937 rng(seed);
  size_t samples = 0, identical = 0, off_by_more = 0;
  int worst = 0, worst_trial = -1;
  for (int trial = 0; trial < trials; ++trial) {
    const Image src = RandomPicture(rng, cs.w, cs.h, cs.smooth);
    const Mesh m = RandomMesh(rng, cs.w, cs.h, 3 + trial % 40);
    ASSERT_FALSE(m.tris.empty());
    const std::vector<Knot> dst = Displace(rng, m, cs.w, cs.h, cs.amplitude, cs.fixed_hull);
    const Warped fast = WarpBoth(Fast, src, m.knots, dst, m.tris);
    const Warped ref = WarpBoth(Reference, src, m.knots, dst, m.tris);
    const Comparison c = Compare(fast, ref);
    ASSERT_EQ(c.coverage_mismatch, 0u) << "trial " << trial << ": the fast warp covers other pixels than the reference";
    ASSERT_GT(c.covered, 0u);
    if (c.max_diff > worst) worst = c.max_diff, worst_trial = trial;
    off_by_more += c.samples - c.identical - c.off_by_one;
    samples += c.samples;
    identical += c.identical;
  }
  const double share = double(identical) / samples;
  std::printf("%dx%d %s, displacement %.1f px: %.4f of %zu samples identical, %zu off by more than 1 (worst %d)\n",
              cs.w, cs.h, cs.smooth ? "smooth" : "noise", cs.amplitude, share, samples, off_by_more, worst);
  EXPECT_LE(worst, 1) << "first in trial " << worst_trial << ": " << off_by_more << " of " << samples
                      << " samples differ from the reference by more than one grey level";
  EXPECT_GE(double(samples - off_by_more) / samples, 0.99) << "identical or within one grey level";
  EXPECT_GE(share, min_identical) << "share of samples identical to the reference (measured golden figure)";
  ::testing::Test::RecordProperty("identical_share", std::to_string(share));
}

// A random span of the 203x117 test picture in 32.32 fixed point: steps
// forwards, backwards, steep, tiny. False when it leaves the picture (the
// SIMD span code needs positions inside).
struct FixedSpan {
  int n = 0;
  int64_t sx = 0, sy = 0, gx = 0, gy = 0;
};
bool RandomSpanInside(std::mt19937& rng, int trial, int max_len, FixedSpan* span) {
  std::uniform_real_distribution<double> px(0, 202), py(0, 116), step(-1.7, 1.7);
  std::uniform_int_distribution<int> len(1, max_len);
  const int n = len(rng);
  const double x0 = px(rng), y0 = py(rng), dx = step(rng) * (trial % 3 ? 1 : 0.01), dy = step(rng) * (trial % 2);
  const double x1 = x0 + dx * (n - 1), y1 = y0 + dy * (n - 1);
  if (x1 < 0 || x1 > 201.9 || y1 < 0 || y1 > 115.9) return false;
  *span = FixedSpan{n, std::llround(x0 * 4294967296.0), std::llround(y0 * 4294967296.0),
                    std::llround(dx * 4294967296.0), std::llround(dy * 4294967296.0)};
  return true;
}

// Most random spans must have gone through the SIMD code where the CPU has it.
void ExpectManySimdSpans(int simd_spans) {
#if defined(__x86_64__)
  if (__builtin_cpu_supports("sse4.1") && __builtin_cpu_supports("ssse3")) {
    EXPECT_GT(simd_spans, 1000);
  }
#else
  (void)simd_spans;
#endif
}

// The SIMD sampler gives the portable one's bytes exactly, on random spans
// anywhere inside the picture.
TEST(WarpTest, SimdSamplerEqualsPortableSampler) {
  std::mt19937 rng(21);
  const Image src = RandomPicture(rng, 203, 117, false);
  int simd_spans = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    FixedSpan sp;
    if (!RandomSpanInside(rng, trial, 300, &sp)) continue;
    std::vector<uint8_t> a(size_t(sp.n) * 3, 0), b(size_t(sp.n) * 3, 1);
    SampleSpanPortable(src, sp.n, sp.sx, sp.sy, sp.gx, sp.gy, false, a.data());
    if (!SampleSpanSimd(src, sp.n, sp.sx, sp.sy, sp.gx, sp.gy, b.data())) continue;
    ++simd_spans;
    ASSERT_EQ(a, b) << "trial " << trial;
  }
  std::printf("%d spans through the SIMD sampler\n", simd_spans);
  ExpectManySimdSpans(simd_spans);
}

TEST(WarpTest, SimdSpanErrorEqualsPortableSpanError) {
  // The knot search's fused sample-and-compare span against sampling the
  // portable way and comparing: the same sum on every span, target pixels
  // strided as on a coarse grid.
  std::mt19937 rng(22);
  const Image src = RandomPicture(rng, 203, 117, false);
  const Image target = RandomPicture(rng, 203 * 5, 117, true);  // room for a stride of 5 pixels
  std::uniform_int_distribution<int> stride(1, 5);
  int simd_spans = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    FixedSpan sp;
    if (!RandomSpanInside(rng, trial, 150, &sp)) continue;
    const int g = stride(rng);
    // The target span ends on the buffer's last pixel now and then.
    const size_t last = target.pixels.size() - 3;
    const size_t first = trial % 7 == 0 && last >= size_t(sp.n - 1) * 3 * g ? last - size_t(sp.n - 1) * 3 * g
                                                                            : size_t(trial % 50) * 3;
    const uint8_t* t = target.pixels.data() + first;
    const uint64_t slow = SpanErrorPortable(src, sp.n, sp.sx, sp.sy, sp.gx, sp.gy, t, 3 * g);
    uint64_t fast = ~uint64_t{0};
    if (!SpanErrorSimd(src, sp.n, sp.sx, sp.sy, sp.gx, sp.gy, t, 3 * g, &fast)) continue;
    ++simd_spans;
    ASSERT_EQ(fast, slow) << "trial " << trial;
  }
  std::printf("%d spans through the SIMD span error\n", simd_spans);
  ExpectManySimdSpans(simd_spans);
}

TEST(WarpTest, SubpixelTranslationOfCheckerboard) {
  // The smallest case: the two-triangle mesh of a 16x16 0/255 checkerboard
  // moved by a sub-pixel shift. Pixel (0,0) samples the source at
  // (0.03302, 0.09721): bilinear 31.57 -> 32. Truncating the fraction to
  // 1/256 pixel (8/256, 24/256) gives 30.38 -> 30.
  const int w = 16, h = 16;
  Image src(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c) src.row(y)[3 * x + c] = ((x + y) & 1) ? 255 : 0;
  const std::vector<IntPoint> pts = {{0, 0}, {(w - 1) * kSub, 0}, {(w - 1) * kSub, (h - 1) * kSub}, {0, (h - 1) * kSub}};
  const std::vector<Triangle> tris = Triangulate(pts);
  std::vector<Knot> sk, dk;
  for (const IntPoint& p : pts) sk.push_back(Knot{p.x / float(kSub), p.y / float(kSub)});
  for (const Knot& k : sk) dk.push_back(Knot{k.x - 0.03302f, k.y - 0.09721f});
  Image fast(w, h), ref(w, h);
  WarpMesh(src, sk, dk, tris, &fast);
  WarpMeshReference(src, sk, dk, tris, &ref);
  EXPECT_EQ(ref.row(0)[0], 32);
  EXPECT_LE(std::abs(fast.row(0)[0] - ref.row(0)[0]), 1) << "fast " << int(fast.row(0)[0]) << ", reference " << int(ref.row(0)[0]);
}

Image Checkerboard(int w, int h) {
  Image img(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c) img.row(y)[3 * x + c] = ((x + y) & 1) ? 255 : 0;
  return img;
}

TEST(WarpTest, WideFrameScaledCheckerboard) {
  // A 1280x720 frame (a usual call size), the two-triangle mesh of its
  // corners zoomed by 1% about the centre: rows are long, so any error in the
  // per-pixel source step adds up along them. The scale is chosen so that
  // the step, 65536 / 1.00997865 = 64888.5 in 1/65536 pixel, rounds worst.
  const int w = 1280, h = 720;
  const Image src = Checkerboard(w, h);
  const std::vector<IntPoint> pts = {{0, 0}, {(w - 1) * kSub, 0}, {(w - 1) * kSub, (h - 1) * kSub}, {0, (h - 1) * kSub}};
  const std::vector<Triangle> tris = Triangulate(pts);
  std::vector<Knot> sk, dk;
  const float scale = 1.00997865f;
  for (const IntPoint& p : pts) {
    sk.push_back(Knot{p.x / float(kSub), p.y / float(kSub)});
    dk.push_back(Knot{(sk.back().x - 640) * scale + 640, (sk.back().y - 360) * scale + 360});
  }
  Image fast(w, h), ref(w, h);
  WarpMesh(src, sk, dk, tris, &fast);
  WarpMeshReference(src, sk, dk, tris, &ref);
  int worst = 0, wx = 0, wy = 0;
  size_t over = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const int d = std::abs(fast.row(y)[3 * x] - ref.row(y)[3 * x]);
      over += d > 1;
      if (d > worst) worst = d, wx = x, wy = y;
    }
  EXPECT_LE(worst, 1) << over << " pixels differ by more than 1; worst at (" << wx << "," << wy << "): fast "
                      << int(fast.row(wy)[3 * wx]) << ", reference " << int(ref.row(wy)[3 * wx]);
}

TEST(WarpTest, MatchesReferenceOnWideFrames) {
  CheckAgainstReference({1280, 720, false, 3.0, true}, 4, 12, 0.88);
}

TEST(WarpTest, MatchesReferenceSmoothPictureNoFolds) {
  CheckAgainstReference({64, 48, true, 1.5, true}, 120, 1, 0.97);
}

TEST(WarpTest, MatchesReferenceSmoothPictureOddSize) {
  CheckAgainstReference({97, 61, true, 2.5, true}, 120, 2, 0.97);
}

TEST(WarpTest, MatchesReferenceNoisePicture) {
  // Pure noise has the steepest gradients, where the fast path's fixed-point
  // sampling (positions to 1/256 pixel) differs from the reference most:
  // still never by more than one.
  CheckAgainstReference({64, 48, false, 2.0, true}, 80, 3, 0.88);
  CheckAgainstReference({97, 61, false, 2.0, true}, 80, 4, 0.88);
}

TEST(WarpTest, MatchesReferenceWithFoldsAndKnotsOutside) {
  // Large displacements fold the mesh (later triangles drawn over earlier
  // ones) and move the hull: coverage and overdraw order must still agree.
  CheckAgainstReference({64, 48, true, 12.0, false}, 120, 5, 0.97);
  CheckAgainstReference({97, 61, true, 20.0, false}, 80, 6, 0.97);
}

TEST(WarpTest, IdentityReproducesSource) {
  std::mt19937 rng(7);
  for (const auto& [w, h] : {std::pair{64, 48}, std::pair{97, 61}}) {
    for (int trial = 0; trial < 30; ++trial) {
      const Image src = RandomPicture(rng, w, h, trial % 2);
      const Mesh m = RandomMesh(rng, w, h, 2 + trial);
      // Into a copy of the source: the whole picture must come out unchanged.
      Image dst = src;
      WarpMesh(src, m.knots, m.knots, m.tris, &dst);
      ASSERT_EQ(dst.pixels, src.pixels) << w << "x" << h << " trial " << trial;
      // Into black: every pixel the mesh covers is the source pixel, and the
      // mesh covers everything but the right column and bottom row (the
      // top-left rule leaves the hull's right and bottom edges out).
      const Warped fast = WarpBoth(Fast, src, m.knots, m.knots, m.tris);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
          const bool inner = x < w - 1 && y < h - 1;
          ASSERT_EQ(fast.covered(x, y), inner) << "pixel " << x << "," << y;
          if (inner) {
            for (int c = 0; c < 3; ++c) ASSERT_EQ(fast.zero.row(y)[3 * x + c], src.row(y)[3 * x + c]);
          }
        }
    }
  }
}

// Draws the mesh one triangle at a time and counts how often each pixel is drawn.
std::vector<int> CoverageCount(const Image& src, const std::vector<Knot>& sk, const std::vector<Knot>& dk,
                               const std::vector<Triangle>& tris) {
  std::vector<int> count(static_cast<size_t>(src.width) * src.height, 0);
  for (const Triangle& t : tris) {
    const Warped one = WarpBoth(Fast, src, sk, dk, {t});
    for (int y = 0; y < src.height; ++y)
      for (int x = 0; x < src.width; ++x) count[static_cast<size_t>(y) * src.width + x] += one.covered(x, y);
  }
  return count;
}

TEST(WarpTest, EachPixelDrawnOnceWithoutFolds) {
  std::mt19937 rng(8);
  int meshes = 0;
  for (const auto& [w, h] : {std::pair{64, 48}, std::pair{97, 61}}) {
    for (int trial = 0; trial < 40; ++trial) {
      const Image src = RandomPicture(rng, w, h, true);
      const Mesh m = RandomMesh(rng, w, h, 4 + trial);
      std::vector<Knot> dst = Displace(rng, m, w, h, 2.0, true);
      if (Folds(dst, m.tris)) dst = m.knots;  // keep to meshes without folds
      const std::vector<int> count = CoverageCount(src, m.knots, dst, m.tris);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
          const int n = count[static_cast<size_t>(y) * w + x];
          if (x < w - 1 && y < h - 1) {
            ASSERT_EQ(n, 1) << w << "x" << h << " trial " << trial << ": pixel " << x << "," << y << " drawn " << n
                            << " times";
          } else {
            ASSERT_EQ(n, 0) << "pixel " << x << "," << y << " on the right or bottom hull edge";
          }
        }
      ++meshes;
    }
  }
  EXPECT_EQ(meshes, 80);
}

TEST(WarpTest, SharedEdgesThroughPixelCentres) {
  // Knots at whole pixels put many pixel centres exactly on edges and
  // vertices, the case the top-left rule exists for.
  std::mt19937 rng(9);
  const int w = 64, h = 48;
  for (int trial = 0; trial < 30; ++trial) {
    Mesh m;
    const int32_t W = (w - 1) * kSub, H = (h - 1) * kSub;
    m.points = {{0, 0}, {W, 0}, {W, H}, {0, H}};
    for (int i = 0; i < 10 + trial; ++i)
      m.points.push_back({int32_t(rng() % w) * kSub, int32_t(rng() % h) * kSub});
    m.points.push_back({W / 2 / kSub * kSub, 0});
    m.tris = Triangulate(m.points);
    for (const IntPoint& p : m.points) m.knots.push_back(Knot{p.x / float(kSub), p.y / float(kSub)});
    const Image src = RandomPicture(rng, w, h, false);
    const std::vector<int> count = CoverageCount(src, m.knots, m.knots, m.tris);
    for (int y = 0; y < h - 1; ++y)
      for (int x = 0; x < w - 1; ++x) ASSERT_EQ(count[y * w + x], 1) << "trial " << trial << " pixel " << x << "," << y;
    const Warped fast = WarpBoth(Fast, src, m.knots, m.knots, m.tris);
    const Warped ref = WarpBoth(Reference, src, m.knots, m.knots, m.tris);
    const Comparison c = Compare(fast, ref);
    EXPECT_EQ(c.coverage_mismatch, 0u);
    EXPECT_EQ(c.max_diff, 0);
  }
}

TEST(WarpTest, GridRenderEqualsFullRenderOnItsPixels) {
  // The encoder's sparse analysis render: pixels on the grid get exactly the
  // full render's value, all others are left alone.
  std::mt19937 rng(11);
  for (int grid : {2, 3, 4}) {
    for (int trial = 0; trial < 30; ++trial) {
      const int w = trial % 2 ? 97 : 64, h = trial % 2 ? 61 : 48;
      const Image src = RandomPicture(rng, w, h, trial % 3 != 0);
      const Mesh m = RandomMesh(rng, w, h, 3 + trial);
      const std::vector<Knot> dst = Displace(rng, m, w, h, trial % 4 == 0 ? 15.0 : 2.0, trial % 4 != 0);
      Image full = Filled(w, h, 0), sparse = Filled(w, h, 0), sparse255 = Filled(w, h, 255);
      WarpMesh(src, m.knots, dst, m.tris, &full);
      WarpMesh(src, m.knots, dst, m.tris, &sparse, grid);
      WarpMesh(src, m.knots, dst, m.tris, &sparse255, grid);
      Image full255 = Filled(w, h, 255);
      WarpMesh(src, m.knots, dst, m.tris, &full255);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
          for (int c = 0; c < 3; ++c) {
            const size_t i = (static_cast<size_t>(y) * w + x) * 3 + c;
            if (x % grid == 0 && y % grid == 0) {
              ASSERT_EQ(sparse.pixels[i], full.pixels[i]) << "grid " << grid << " trial " << trial << " pixel " << x << "," << y;
              ASSERT_EQ(sparse255.pixels[i], full255.pixels[i]);
            } else {
              ASSERT_EQ(sparse.pixels[i], 0) << "grid " << grid << ": off-grid pixel " << x << "," << y << " drawn";
              ASSERT_EQ(sparse255.pixels[i], 255);
            }
          }
    }
  }
}

// A case for measuring errors: a picture (smooth in two trials of three),
// a smooth target and a random mesh of `knots` knots, at one of two sizes.
struct ErrorCase {
  int w, h;
  Image src, target_image;
  Mesh m;
  ErrorCase(std::mt19937& rng, int trial, int knots)
      : w(trial % 2 ? 97 : 64),
        h(trial % 2 ? 61 : 48),
        src(RandomPicture(rng, w, h, trial % 3 != 0)),
        target_image(RandomPicture(rng, w, h, true)),
        m(RandomMesh(rng, w, h, knots)) {}
  FrameView target() const { return FrameView{target_image.pixels.data(), w, h, static_cast<std::ptrdiff_t>(w) * 3}; }
};

TEST(WarpTest, MeasuredErrorIsTheErrorOfTheRender) {
  // The encoder's knot search measures its triangles' error row by row
  // (edges found by a multiplication, spans by the fused sample-and-compare)
  // against drawing each triangle on the grid and comparing the pixels it
  // drew with the target, the slow way: the same samples but for pixels
  // whose centres lie on an edge (at most the two ends of a row of a
  // triangle), so the same sum within those.
  std::mt19937 rng(12);
  for (int grid : {1, 2, 5}) {
    for (int trial = 0; trial < 20; ++trial) {
      const ErrorCase ec(rng, trial, 3 + trial);
      const int w = ec.w, h = ec.h;
      const Image& src = ec.src;
      const Image& target_image = ec.target_image;
      const FrameView target = ec.target();
      const Mesh& m = ec.m;
      const std::vector<Knot> dst = Displace(rng, m, w, h, trial % 4 == 0 ? 15.0 : 2.0, trial % 4 != 0);
      uint64_t total = 0;
      for (const Triangle& t : m.tris) {
        Image zero = Filled(w, h, 0), full = Filled(w, h, 255);
        WarpMesh(src, m.knots, dst, {t}, &zero, grid);
        WarpMesh(src, m.knots, dst, {t}, &full, grid);
        uint64_t sum = 0, samples = 0;
        int rows = 0;
        for (int y = 0; y < h; y += grid) {
          bool row = false;
          for (int x = 0; x < w; x += grid) {
            const size_t i = (static_cast<size_t>(y) * w + x) * 3;
            if (zero.pixels[i] != full.pixels[i] || zero.pixels[i + 1] != full.pixels[i + 1] ||
                zero.pixels[i + 2] != full.pixels[i + 2])
              continue;  // not drawn
            for (int c = 0; c < 3; ++c) sum += std::abs(int(zero.pixels[i + c]) - int(target_image.pixels[i + c]));
            samples += 3, row = true;
          }
          rows += row;
        }
        const WarpError e = MeasureWarpError(src, m.knots, dst, {t}, target, grid);
        const int64_t extra = std::abs(int64_t(e.samples) - int64_t(samples)) / 3;
        ASSERT_LE(extra, 2 * (rows + 1)) << "grid " << grid << " trial " << trial;
        ASSERT_LE(std::abs(int64_t(e.sum) - int64_t(sum)), 765 * 2 * (rows + 1)) << "grid " << grid << " trial " << trial;
        if (samples > 300) {
          EXPECT_NEAR(double(e.samples), double(samples), 0.05 * double(samples));
          EXPECT_NEAR(e.mean(), double(sum) / double(samples), 0.03 * double(sum) / double(samples) + 0.05);
        }
        total += e.sum;
      }
      // Told to give up above a sum it reaches, it may stop early, with a
      // sum above the limit; above the whole sum it measures it all.
      const WarpError all = MeasureWarpError(src, m.knots, dst, m.tris, target, grid);
      EXPECT_EQ(all.sum, total);
      if (all.sum > 1) {
        const WarpError part = MeasureWarpError(src, m.knots, dst, m.tris, target, grid, all.sum / 2);
        EXPECT_GT(part.sum, all.sum / 2);
        EXPECT_LE(part.sum, all.sum);
        const WarpError whole = MeasureWarpError(src, m.knots, dst, m.tris, target, grid, all.sum);
        EXPECT_EQ(whole.sum, all.sum);
        EXPECT_EQ(whole.samples, all.samples);
      }
    }
  }
}

// Whether the displacement turned triangle t over, in doubles.
bool TurnedOver(const std::vector<Knot>& from, const std::vector<Knot>& to, const Triangle& t) {
  auto orient = [&](const std::vector<Knot>& k) {
    return (double(k[t.b].x) - k[t.a].x) * (double(k[t.c].y) - k[t.a].y) -
           (double(k[t.b].y) - k[t.a].y) * (double(k[t.c].x) - k[t.a].x);
  };
  return orient(from) * orient(to) < 0;
}

TEST(WarpTest, TurnedTrianglesHiddenAreLeftOutAndTheRestCoverThePicture) {
  // The knot search leaves out triangles the knots turned over (the
  // receiver draws them under the rest): the sum is the other triangles'
  // sum, and with the hull fixed those still cover every pixel.
  std::mt19937 rng(33);
  size_t turned_seen = 0;
  for (int trial = 0; trial < 24; ++trial) {
    const ErrorCase ec(rng, trial, 10 + trial);
    const int w = ec.w, h = ec.h;
    const FrameView target = ec.target();
    const Mesh& m = ec.m;
    const std::vector<Knot> dst = Displace(rng, m, w, h, trial % 2 ? 15.0 : 6.0, true);
    uint64_t kept_sum = 0, kept_samples = 0;
    std::vector<Triangle> kept;
    for (const Triangle& t : m.tris) {
      if (TurnedOver(m.knots, dst, t)) {
        ++turned_seen;
        const WarpError e = MeasureWarpError(ec.src, m.knots, dst, {t}, target, 1, UINT64_MAX, TurnedTriangles::kHidden);
        EXPECT_EQ(e.samples, 0u);
        continue;
      }
      kept.push_back(t);
      const WarpError e = MeasureWarpError(ec.src, m.knots, dst, {t}, target, 1);
      kept_sum += e.sum, kept_samples += e.samples;
    }
    const WarpError hidden = MeasureWarpError(ec.src, m.knots, dst, m.tris, target, 1, UINT64_MAX, TurnedTriangles::kHidden);
    EXPECT_EQ(hidden.sum, kept_sum) << "trial " << trial;
    EXPECT_EQ(hidden.samples, kept_samples) << "trial " << trial;
    Image zero = Filled(w, h, 0), full = Filled(w, h, 255);
    WarpMesh(ec.src, m.knots, dst, kept, &zero);
    WarpMesh(ec.src, m.knots, dst, kept, &full);
    size_t missed = 0;
    for (size_t i = 0; i < zero.pixels.size(); i += 3) missed += zero.pixels[i] != full.pixels[i];
    // Only pixels whose centres lie on an edge with a turned triangle may be missed.
    EXPECT_LE(missed, size_t(w + h)) << "trial " << trial;
  }
  EXPECT_GT(turned_seen, 20u);
}

TEST(WarpTest, RememberedErrorsAreTheMeasuredErrors) {
  // The knot search's memo against measuring every time, in a search-like
  // walk: one knot at a time tries a few places (some it tried before,
  // some new), under limits that stop some measurements, and keeps one.
  std::mt19937 rng(21);
  size_t remembered_whole = 0, stopped = 0;
  for (int grid : {1, 3, 5}) {
    for (int trial = 0; trial < 6; ++trial) {
      const TurnedTriangles turned = trial % 2 ? TurnedTriangles::kHidden : TurnedTriangles::kCounted;
      const ErrorCase ec(rng, trial, 8 + trial);
      const int w = ec.w, h = ec.h;
      const Image& src = ec.src;
      const FrameView target = ec.target();
      const Mesh& m = ec.m;
      std::vector<std::vector<Triangle>> incident(m.knots.size());
      std::vector<std::vector<uint32_t>> ids(m.knots.size());
      for (size_t id = 0; id < m.tris.size(); ++id)
        for (uint16_t v : {m.tris[id].a, m.tris[id].b, m.tris[id].c})
          incident[v].push_back(m.tris[id]), ids[v].push_back(uint32_t(id));
      MeshErrorMemo memo;
      memo.Reset(m.tris.size());
      std::vector<Knot> dst = Displace(rng, m, w, h, trial % 2 ? 6.0 : 2.0, true);
      std::uniform_int_distribution<size_t> pick(4, m.knots.size() - 1);  // not the corners
      // Places a knot tries: where it is and half a pixel along either axis,
      // so that places come back, under other limits.
      const Knot along[4] = {{0.5f, 0}, {-0.5f, 0}, {0, 0.5f}, {0, -0.5f}};
      std::uniform_int_distribution<int> side(0, 3), loose(0, 2);
      for (int visit = 0; visit < 60; ++visit) {
        const size_t k = pick(rng);
        const Knot home = dst[k];
        Knot best_place = home;
        uint64_t best = UINT64_MAX;
        for (int j = 0; j < 4; ++j) {
          const Knot& d = along[side(rng)];
          dst[k] = j == 0 ? home : Knot{home.x + d.x, home.y + d.y};
          const WarpError whole = MeasureWarpError(src, m.knots, dst, incident[k], target, grid, UINT64_MAX, turned);
          const uint64_t limit = j == 0 ? UINT64_MAX : best / 2 + loose(rng) * (best / 2);  // a half, once or 1.5 times the best
          const WarpError e = memo.Measure(src, m.knots, dst, m.tris, ids[k], target, grid, limit, turned);
          if (whole.sum <= limit) {
            ASSERT_EQ(e.sum, whole.sum) << "grid " << grid << " trial " << trial << " visit " << visit;
            ASSERT_EQ(e.samples, whole.samples);
            ++remembered_whole;
          } else {
            ASSERT_GT(e.sum, limit);
            ASSERT_LE(e.sum, whole.sum);
            ++stopped;
          }
          if (e.sum < best) best = e.sum, best_place = dst[k];
        }
        dst[k] = best_place;
      }
      // A new target: nothing measured before holds.
      const Image other_image = RandomPicture(rng, w, h, true);
      const FrameView other{other_image.pixels.data(), w, h, static_cast<std::ptrdiff_t>(w) * 3};
      memo.Reset(m.tris.size());
      for (size_t k = 4; k < m.knots.size(); ++k) {
        const WarpError e = memo.Measure(src, m.knots, dst, m.tris, ids[k], other, grid, UINT64_MAX, turned);
        const WarpError whole = MeasureWarpError(src, m.knots, dst, incident[k], other, grid, UINT64_MAX, turned);
        ASSERT_EQ(e.sum, whole.sum);
        ASSERT_EQ(e.samples, whole.samples);
      }
    }
  }
  EXPECT_GT(remembered_whole, 500u);
  EXPECT_GT(stopped, 50u);
}

TEST(WarpTest, BadInputsLeaveDestinationAlone) {
  std::mt19937 rng(10);
  const Image src = RandomPicture(rng, 32, 24, true);
  const Mesh m = RandomMesh(rng, 32, 24, 6);
  // Wrong destination size: nothing drawn.
  Image small = Filled(16, 12, 7);
  WarpMesh(src, m.knots, m.knots, m.tris, &small);
  EXPECT_TRUE(std::all_of(small.pixels.begin(), small.pixels.end(), [](uint8_t v) { return v == 7; }));
  // Triangles naming knots that do not exist are skipped, not read.
  Image dst = Filled(32, 24, 7);
  const std::vector<Triangle> bad = {Triangle{0, 1, 999}};
  WarpMesh(src, m.knots, m.knots, bad, &dst);
  WarpMeshReference(src, m.knots, m.knots, bad, &dst);
  EXPECT_TRUE(std::all_of(dst.pixels.begin(), dst.pixels.end(), [](uint8_t v) { return v == 7; }));
  // Degenerate (zero-area) destination triangles draw nothing.
  std::vector<Knot> flat = m.knots;
  for (Knot& k : flat) k.y = 5.f;
  WarpMesh(src, m.knots, flat, m.tris, &dst);
  EXPECT_TRUE(std::all_of(dst.pixels.begin(), dst.pixels.end(), [](uint8_t v) { return v == 7; }));
}

}  // namespace
}  // namespace knotcast
