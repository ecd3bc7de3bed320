#include "warp.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

#include "knotcast/rbf.h"

namespace knotcast {
namespace {

// One edge a->b of a positively oriented triangle: inside is A*x + B*y + C > 0.
// C = a.x*b.y - a.y*b.x, so the same edge seen from the neighbouring triangle
// (b->a) has exactly the negated coefficients and the two triangles split the
// pixels on it between them without gap or overlap.
struct Edge {
  double A, B, C;
  double neg_inv_a;  // -1 / A (0 when A is 0), for RowSpan<false>
};

struct TriangleSetup {
  Edge e[3];
  double m[6];  // destination (x, y) -> source: sx = m0 x + m1 y + m2, sy = m3 x + m4 y + m5
  int ymin, ymax;
  bool valid = false;
};

TriangleSetup Setup(const Knot& d0, const Knot& d1in, const Knot& d2in, const Knot& s0, const Knot& s1in,
                    const Knot& s2in, int width, int height) {
  TriangleSetup t;
  Knot d1 = d1in, d2 = d2in, s1 = s1in, s2 = s2in;
  double orient = (double(d1.x) - d0.x) * (double(d2.y) - d0.y) - (double(d1.y) - d0.y) * (double(d2.x) - d0.x);
  if (orient < 0) {
    std::swap(d1, d2);
    std::swap(s1, s2);
    orient = -orient;
  }
  if (!(orient > 1e-9)) return t;
  const Knot* v[3] = {&d0, &d1, &d2};
  for (int i = 0; i < 3; ++i) {
    const Knot& a = *v[i];
    const Knot& b = *v[(i + 1) % 3];
    t.e[i].A = double(a.y) - double(b.y);
    t.e[i].B = double(b.x) - double(a.x);
    t.e[i].C = double(a.x) * double(b.y) - double(a.y) * double(b.x);
    t.e[i].neg_inv_a = t.e[i].A != 0 ? -1.0 / t.e[i].A : 0.0;
  }
  // M = S * D^-1 with D, S the edge vectors from vertex 0.
  const double dx1 = double(d1.x) - d0.x, dy1 = double(d1.y) - d0.y;
  const double dx2 = double(d2.x) - d0.x, dy2 = double(d2.y) - d0.y;
  const double inv = 1.0 / (dx1 * dy2 - dx2 * dy1);
  const double i00 = dy2 * inv, i01 = -dx2 * inv, i10 = -dy1 * inv, i11 = dx1 * inv;
  const double sx1 = double(s1.x) - s0.x, sy1 = double(s1.y) - s0.y;
  const double sx2 = double(s2.x) - s0.x, sy2 = double(s2.y) - s0.y;
  t.m[0] = sx1 * i00 + sx2 * i10;
  t.m[1] = sx1 * i01 + sx2 * i11;
  t.m[3] = sy1 * i00 + sy2 * i10;
  t.m[4] = sy1 * i01 + sy2 * i11;
  t.m[2] = s0.x - t.m[0] * d0.x - t.m[1] * d0.y;
  t.m[5] = s0.y - t.m[3] * d0.x - t.m[4] * d0.y;
  const double ylo = std::min({double(d0.y), double(d1.y), double(d2.y)});
  const double yhi = std::max({double(d0.y), double(d1.y), double(d2.y)});
  t.ymin = std::max(0, static_cast<int>(std::ceil(std::clamp(ylo, -1.0, double(height)))));
  t.ymax = std::min(height - 1, static_cast<int>(std::floor(std::clamp(yhi, -1.0, double(height)))));
  (void)width;
  t.valid = true;
  return t;
}

// The pixels [*lo, *hi] of row y inside the triangle (empty when lo > hi).
// Not `exact`, each edge's bound is a multiplication instead of a division:
// a pixel whose centre is on an edge (within a rounding) may then go to
// either triangle or both. That is for measuring an error, not for
// drawing: the knot search finds the span of every row of every candidate,
// and the divisions showed in its profile.
template <bool exact>
void RowSpan(const TriangleSetup& t, int y, int width, int* lo, int* hi) {
  double xlo = -1, xhi = width;  // inclusive lower bound, exclusive upper bound
  for (const Edge& e : t.e) {
    const double k = e.B * y + e.C;
    if (e.A > 0) {
      xlo = std::max(xlo, exact ? -k / e.A : k * e.neg_inv_a);  // x >= t
    } else if (e.A < 0) {
      xhi = std::min(xhi, exact ? -k / e.A : k * e.neg_inv_a);  // x < t
    } else if (!(k > 0 || (k == 0 && e.B > 0))) {
      *lo = 1;
      *hi = 0;
      return;
    }
  }
  *lo = std::max(0, static_cast<int>(std::ceil(std::clamp(xlo, -1.0, double(width)))));
  *hi = std::min(width - 1, static_cast<int>(std::ceil(std::clamp(xhi, -1.0, double(width)))) - 1);
}

bool Inside(const TriangleSetup& t, int x, int y) {
  for (const Edge& e : t.e) {
    const double k = e.B * y + e.C;
    if (e.A > 0) {
      if (!(x >= -k / e.A)) return false;
    } else if (e.A < 0) {
      if (!(x < -k / e.A)) return false;
    } else if (!(k > 0 || (k == 0 && e.B > 0))) {
      return false;
    }
  }
  return true;
}

bool SetupTriangle(const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, const Triangle& tri,
                   int width, int height, TriangleSetup* t) {
  const size_t n = std::min(src_knots.size(), dst_knots.size());
  if (tri.a >= n || tri.b >= n || tri.c >= n) return false;
  *t = Setup(dst_knots[tri.a], dst_knots[tri.b], dst_knots[tri.c], src_knots[tri.a], src_knots[tri.b],
             src_knots[tri.c], width, height);
  return t->valid;
}

}  // namespace

namespace {

// Source positions step in 32.32 fixed point: no visible drift along even
// the widest row; the sampler uses the top 16 fractional bits.
constexpr double kFixedOne = 4294967296.0;

// v in 32.32 fixed point, rounded half away from zero, v clamped to
// +-2^16 (positions are within a few pictures of the frame; a steeper
// per-pixel step than that, from a sliver of a triangle, would overflow the
// products the spans make). Inline: std::llround is a library call, and the
// TPS warp makes one per 4..16 pixels.
inline int64_t ToFixed(double v) {
  const double t = std::clamp(v, -65536.0, 65536.0) * kFixedOne;
  return static_cast<int64_t>(t >= 0 ? t + 0.5 : t - 0.5);
}

// Bilinear sampling of a span: n source positions starting at (sx, sy) and
// stepping by (gsx, gsy), 32.32 fixed point, written as n BGR pixels to
// out. Positions are rounded to 1/256 pixel and weighted in integers,
// vertically first:
//   v(x) = (p(x, y0) (256 - fy) + p(x, y0 + 1) fy) >> 1          (15 bits)
//   pixel = (v(x0) (256 - fx) + v(x0 + 1) fx + 2^14) >> 15,
// the same in the portable and the SIMD samplers, bit for bit.
constexpr int32_t kHalfStep = 128;  // 16.16 -> nearest 1/256

struct SpanGeometry {
  int32_t xmax, ymax;  // largest 16.16 position whose rounded x0 + 1, y0 + 1 stay inside
};

inline SpanGeometry GeometryOf(const Image& src) {
  return SpanGeometry{((src.width - 1) << 16) - 1 - kHalfStep, ((src.height - 1) << 16) - 1 - kHalfStep};
}

inline void SamplePixel(const uint8_t* s, int stride, int32_t cx, int32_t cy, uint8_t* out) {
  cx += kHalfStep, cy += kHalfStep;
  const int x0 = cx >> 16, y0 = cy >> 16;
  const uint32_t fx = (cx >> 8) & 0xFF, fy = (cy >> 8) & 0xFF;
  const uint8_t* p = s + y0 * stride + x0 * 3;
  const uint8_t* q = p + stride;
  for (int c = 0; c < 3; ++c) {
    const uint32_t left = (p[c] * (256 - fy) + q[c] * fy) >> 1;
    const uint32_t right = (p[c + 3] * (256 - fy) + q[c + 3] * fy) >> 1;
    out[c] = static_cast<uint8_t>((left * (256 - fx) + right * fx + (1u << 14)) >> 15);
  }
}

}  // namespace

void SampleSpanPortable(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy, bool clamp,
                        uint8_t* out) {
  const SpanGeometry g = GeometryOf(src);
  const uint8_t* s = src.pixels.data();
  const int stride = src.width * 3;
  for (int i = 0; i < n; ++i, sx += gsx, sy += gsy, out += 3) {
    int32_t cx = static_cast<int32_t>(sx >> 16), cy = static_cast<int32_t>(sy >> 16);
    if (clamp) {
      cx = static_cast<int32_t>(std::clamp<int64_t>(sx >> 16, 0, g.xmax));
      cy = static_cast<int32_t>(std::clamp<int64_t>(sy >> 16, 0, g.ymax));
    }
    SamplePixel(s, stride, cx, cy, out);
  }
}

#if defined(__x86_64__) || defined(__i386__)
namespace {

// The 16-bit lanes (b0 g0 r0 b1 g1 r1 . .) after the vertical step, as the
// pairs (x0, x0 + 1) of each channel for madd.
#define KNOTCAST_PAIRS 0, 1, 6, 7, 2, 3, 8, 9, 4, 5, 10, 11, -1, -1, -1, -1

// One bilinear sample at (sx, sy) (32.32), its b g r in the low three
// bytes and 0 in the fourth: the arithmetic of SamplePixel, four channels
// at once (the fourth a copy of nothing).
__attribute__((target("ssse3,sse4.1"), always_inline)) inline __m128i BilinearSse41(const uint8_t* s, int stride,
                                                                                     int64_t sx, int64_t sy,
                                                                                     __m128i pairs, __m128i round) {
  const int32_t cx = static_cast<int32_t>(sx >> 16) + kHalfStep, cy = static_cast<int32_t>(sy >> 16) + kHalfStep;
  const int fx = (cx >> 8) & 0xFF, fy = (cy >> 8) & 0xFF;
  const uint8_t* p = s + (cy >> 16) * stride + (cx >> 16) * 3;
  const __m128i top = _mm_cvtepu8_epi16(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p)));
  const __m128i bottom = _mm_cvtepu8_epi16(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p + stride)));
  const __m128i v = _mm_srli_epi16(_mm_add_epi16(_mm_mullo_epi16(top, _mm_set1_epi16(int16_t(256 - fy))),
                                                 _mm_mullo_epi16(bottom, _mm_set1_epi16(int16_t(fy)))),
                                   1);
  __m128i r = _mm_madd_epi16(_mm_shuffle_epi8(v, pairs), _mm_set1_epi32((fx << 16) | (256 - fx)));
  r = _mm_srli_epi32(_mm_add_epi32(r, round), 15);
  r = _mm_packus_epi16(_mm_packus_epi32(r, r), r);
  return _mm_cvtsi32_si128(_mm_cvtsi128_si32(r));
}

// SSSE3 + SSE4.1, one pixel per step.
__attribute__((target("ssse3,sse4.1"))) void SampleSse41(const uint8_t* s, int stride, int n, int64_t sx, int64_t sy,
                                                         int64_t gsx, int64_t gsy, uint8_t* out) {
  const __m128i pairs = _mm_setr_epi8(KNOTCAST_PAIRS);
  const __m128i round = _mm_set1_epi32(1 << 14);
  for (int i = 0; i < n; ++i, sx += gsx, sy += gsy) {
    const uint32_t bgr = static_cast<uint32_t>(_mm_cvtsi128_si32(BilinearSse41(s, stride, sx, sy, pairs, round)));
    // Four bytes, the last one overwritten by the next pixel; the last pixel three.
    std::memcpy(out + 3 * i, &bgr, i + 1 < n ? 4 : 3);
  }
}

// The sum over the span of |sample - target| on all three channels, the
// samples exactly as SampleSse41 makes them; the target's pixels are
// `target_step` bytes apart. The encoder's knot search spends most of its
// time here.
__attribute__((target("ssse3,sse4.1"))) uint64_t SpanErrorSse41(const uint8_t* s, int stride, int n, int64_t sx,
                                                                int64_t sy, int64_t gsx, int64_t gsy,
                                                                const uint8_t* target, int target_step) {
  const __m128i pairs = _mm_setr_epi8(KNOTCAST_PAIRS);
  const __m128i round = _mm_set1_epi32(1 << 14);
  __m128i acc = _mm_setzero_si128();
  for (int i = 0; i < n; ++i, sx += gsx, sy += gsy, target += target_step) {
    // b g r 0 against the target's b g r 0 (three bytes read: the last
    // pixel of a picture has nothing after it).
    const __m128i got = BilinearSse41(s, stride, sx, sy, pairs, round);
    const int32_t want = int32_t(target[0]) | int32_t(target[1]) << 8 | int32_t(target[2]) << 16;
    acc = _mm_add_epi64(acc, _mm_sad_epu8(got, _mm_cvtsi32_si128(want)));
  }
  return static_cast<uint64_t>(_mm_cvtsi128_si64(acc));
}

#undef KNOTCAST_PAIRS


}  // namespace
#endif

namespace {

// Whether the SSE4.1 span code can take this span on this CPU. Its 8-byte
// loads read two bytes past pixel x0 + 1: only the last pixels of the
// picture have nothing there, and spans reaching its last two rows take
// the portable code.
bool SimdSpanFits(const Image& src, int n, int64_t sy, int64_t gsy) {
#if defined(__x86_64__) || defined(__i386__)
  static const bool available = __builtin_cpu_supports("ssse3") && __builtin_cpu_supports("sse4.1");
  if (!available || n <= 0) return false;
  const int64_t ey = sy + int64_t(n - 1) * gsy;
  return (((std::max(sy, ey) >> 16) + kHalfStep) >> 16) < src.height - 2;
#else
  (void)src, (void)n, (void)sy, (void)gsy;
  return false;
#endif
}

// Sum over n pixels and three channels of |px - target|, the target's
// pixels target_step bytes apart.
uint64_t SumAbsDiff(const uint8_t* px, int n, const uint8_t* target, int target_step) {
  uint64_t sum = 0;
  for (int i = 0; i < n; ++i, px += 3, target += target_step)
    sum += std::abs(px[0] - target[0]) + std::abs(px[1] - target[1]) + std::abs(px[2] - target[2]);
  return sum;
}

}  // namespace

bool SampleSpanSimd(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy, uint8_t* out) {
  // (An AVX2 version, two pixels per step, measured slower here: the
  // per-pixel address and weight set-up dominates, not the arithmetic.)
  if (!SimdSpanFits(src, n, sy, gsy)) return false;
#if defined(__x86_64__) || defined(__i386__)
  SampleSse41(src.pixels.data(), src.width * 3, n, sx, sy, gsx, gsy, out);
  return true;
#else
  (void)sx, (void)gsx, (void)out;
  return false;
#endif
}

bool SpanErrorSimd(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy, const uint8_t* target,
                   int target_step, uint64_t* sum) {
  if (!SimdSpanFits(src, n, sy, gsy)) return false;
#if defined(__x86_64__) || defined(__i386__)
  *sum = SpanErrorSse41(src.pixels.data(), src.width * 3, n, sx, sy, gsx, gsy, target, target_step);
  return true;
#else
  (void)sx, (void)gsx, (void)target, (void)target_step, (void)sum;
  return false;
#endif
}

uint64_t SpanErrorPortable(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy,
                           const uint8_t* target, int target_step) {
  std::vector<uint8_t> px(size_t(std::max(n, 0)) * 3);
  SampleSpanPortable(src, n, sx, sy, gsx, gsy, /*clamp=*/false, px.data());
  return SumAbsDiff(px.data(), n, target, target_step);
}

namespace {

// Division by the grid without a division instruction per row (spans are
// a few samples long at coarse grids, so the divider showed in profiles):
// q = v / grid for v >= 0 by a multiply-shift, corrected, so exact.
struct GridRounder {
  int grid;
  uint64_t inverse;  // ceil(2^32 / grid)
  explicit GridRounder(int g) : grid(g), inverse(((uint64_t{1} << 32) + uint64_t(g) - 1) / uint64_t(g)) {}
  int Div(int v) const {
    if (grid == 1) return v;
    int64_t q = int64_t((uint64_t(uint32_t(v)) * inverse) >> 32);
    while (q * grid > v) --q;
    while ((q + 1) * grid <= v) ++q;
    return int(q);
  }
  // The first multiple of the grid at or after v >= 0.
  int Up(int v) const {
    const int q = Div(v);
    return q * grid == v ? v : (q + 1) * grid;
  }
};

// Draws pixels first, first + grid, ... <= last of row y, whose source
// positions start at (sx, sy) and step by (gsx, gsy) per drawn pixel (32.32
// fixed point). `sink.Target(y, first, n)` says where the n pixels go
// (contiguous), `sink.Done(y, first, n, pixels)` takes them.
template <typename Sink>
inline void DrawSpan(const Image& src, int y, int first, int last, const GridRounder& grid, int64_t sx, int64_t sy,
                     int64_t gsx, int64_t gsy, Sink& sink) {
  if (first > last) return;
  const int n = grid.Div(last - first) + 1;
  const SpanGeometry g = GeometryOf(src);
  // The source position is linear along the span: when both ends are
  // inside the picture every pixel is, and the clamps can go.
  const int64_t ex = sx + int64_t(n - 1) * gsx, ey = sy + int64_t(n - 1) * gsy;
  const bool inside = std::min(sx, ex) >= 0 && std::max(sx, ex) >> 16 <= g.xmax && std::min(sy, ey) >= 0 &&
                      std::max(sy, ey) >> 16 <= g.ymax;
  if (inside && sink.Span(src, y, first, n, sx, sy, gsx, gsy)) return;
  uint8_t* px = sink.Target(y, first, n);
  if (!inside || !SampleSpanSimd(src, n, sx, sy, gsx, gsy, px))
    SampleSpanPortable(src, n, sx, sy, gsx, gsy, !inside, px);
  sink.Done(y, first, n, px);
}

// Copies pixels first, first + grid, ... <= last of row y of `src` as they
// are: a span that did not move.
template <typename Sink>
inline void CopySpan(const Image& src, int y, int first, int last, const GridRounder& rounder, Sink& sink) {
  if (first > last) return;
  const int grid = rounder.grid;
  const int n = rounder.Div(last - first) + 1;
  uint8_t* px = sink.Target(y, first, n);
  const uint8_t* from = src.row(y) + first * 3;
  if (grid == 1) {
    if (px != from) std::memcpy(px, from, size_t(n) * 3);
  } else {
    for (int i = 0; i < n; ++i) std::memcpy(px + 3 * i, from + 3 * i * grid, 3);
  }
  sink.Done(y, first, n, px);
}

// Sinks. Writing into an image: with grid 1 the pixels go straight into
// the row; otherwise through a scratch span, then every grid-th pixel.
struct ImageSink {
  static constexpr bool kExactEdges = true;  // a picture: every pixel drawn once
  Image* dst;
  int grid;
  std::vector<uint8_t> scratch;
  bool Stop() const { return false; }
  bool Skips(const std::vector<Knot>&, const std::vector<Knot>&, const Triangle&) const { return false; }
  // A span inside the picture, sampled and taken at once; false: use Target and Done.
  bool Span(const Image&, int, int, int, int64_t, int64_t, int64_t, int64_t) { return false; }
  uint8_t* Target(int y, int first, int n) {
    if (grid == 1) return dst->row(y) + first * 3;
    if (scratch.size() < size_t(n) * 3) scratch.resize(size_t(n) * 3);
    return scratch.data();
  }
  void Done(int y, int first, int n, const uint8_t* px) {
    if (grid == 1) return;
    uint8_t* row = dst->row(y);
    for (int i = 0; i < n; ++i) std::memcpy(row + (first + i * grid) * 3, px + 3 * i, 3);
  }
};

// Whether the knots turned triangle t over: its corners' orientation at
// dst_knots is the opposite of theirs at src_knots (a flat one is not turned).
bool Turned(const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, const Triangle& t) {
  auto orient = [&](const std::vector<Knot>& k) {
    const Knot &a = k[t.a], &b = k[t.b], &c = k[t.c];
    return (double(b.x) - a.x) * (double(c.y) - a.y) - (double(b.y) - a.y) * (double(c.x) - a.x);
  };
  const double before = orient(src_knots), now = orient(dst_knots);
  return (before > 0 && now < 0) || (before < 0 && now > 0);
}

// Comparing with a target frame.
struct ErrorSink {
  static constexpr bool kExactEdges = false;  // an error: a pixel on an edge may count twice or not at all
  const FrameView* target;
  int grid;
  WarpError* e;
  uint64_t give_up_above;
  TurnedTriangles turned;
  std::vector<uint8_t> scratch;
  bool Stop() const { return e->sum > give_up_above; }
  bool Skips(const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, const Triangle& t) const {
    return turned == TurnedTriangles::kHidden && Turned(src_knots, dst_knots, t);
  }
  bool Span(const Image& src, int y, int first, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy) {
    uint64_t sum;
    if (!SpanErrorSimd(src, n, sx, sy, gsx, gsy, target->data + y * target->stride + first * 3, 3 * grid, &sum))
      return false;
    e->sum += sum;
    e->samples += uint64_t(n) * 3;
    return true;
  }
  uint8_t* Target(int, int, int n) {
    if (scratch.size() < size_t(n) * 3) scratch.resize(size_t(n) * 3);
    return scratch.data();
  }
  void Done(int y, int first, int n, const uint8_t* px) {
    e->sum += SumAbsDiff(px, n, target->data + y * target->stride + first * 3, 3 * grid);
    e->samples += uint64_t(n) * 3;
  }
};

// Rasterises each triangle once (top-left rule) and calls
// out(x, y, pixel) with the bilinear sample of `src` for every pixel whose x
// and y are multiples of `grid`.
template <typename Sink>
void RasterMesh(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                const Triangle* tris, size_t count, int grid, Sink& sink) {
  const int w = src.width, h = src.height;
  const GridRounder round_up(grid);
  TriangleSetup t;
  for (size_t i = 0; i < count; ++i) {
    const Triangle& tri = tris[i];
    if (!SetupTriangle(src_knots, dst_knots, tri, w, h, &t) || sink.Skips(src_knots, dst_knots, tri)) continue;
    // A triangle none of whose knots moved shows the view as it is: copied,
    // not sampled (the background of a call, most of the time).
    const bool still = src_knots[tri.a] == dst_knots[tri.a] && src_knots[tri.b] == dst_knots[tri.b] &&
                       src_knots[tri.c] == dst_knots[tri.c];
    const int64_t dsx = ToFixed(t.m[0]);
    const int64_t dsy = ToFixed(t.m[3]);
    for (int y = round_up.Up(t.ymin); y <= t.ymax; y += grid) {
      if (sink.Stop()) return;
      int lo, hi;
      RowSpan<Sink::kExactEdges>(t, y, w, &lo, &hi);
      if (lo > hi) continue;
      if (still) {
        CopySpan(src, y, round_up.Up(lo), hi, round_up, sink);
        continue;
      }
      double fsx = t.m[0] * lo + t.m[1] * y + t.m[2];
      double fsy = t.m[3] * lo + t.m[4] * y + t.m[5];
      fsx = std::clamp(fsx, -2.0 * w, 3.0 * w);  // keeps the fixed-point values in range
      fsy = std::clamp(fsy, -2.0 * h, 3.0 * h);
      int64_t sx = ToFixed(fsx);
      int64_t sy = ToFixed(fsy);
      const int first = round_up.Up(lo);  // the same start value, advanced exactly
      sx += (first - lo) * dsx;
      sy += (first - lo) * dsy;
      if (first > hi) continue;
      DrawSpan(src, y, first, hi, round_up, sx, sy, dsx * grid, dsy * grid, sink);
    }
  }
}

}  // namespace

void WarpMesh(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
              const std::vector<Triangle>& tris, Image* dst, int grid) {
  if (src.width < 2 || src.height < 2 || dst->width != src.width || dst->height != src.height || grid < 1) return;
  ImageSink sink{dst, grid, {}};
  RasterMesh(src, src_knots, dst_knots, tris.data(), tris.size(), grid, sink);
}

WarpError MeasureWarpError(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                           const std::vector<Triangle>& tris, const FrameView& target, int grid,
                           uint64_t give_up_above, TurnedTriangles turned) {
  return MeasureWarpError(src, src_knots, dst_knots, tris.data(), tris.size(), target, grid, give_up_above, turned);
}

WarpError MeasureWarpError(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                           const Triangle* tris, size_t count, const FrameView& target, int grid,
                           uint64_t give_up_above, TurnedTriangles turned) {
  WarpError e;
  if (src.width < 2 || src.height < 2 || target.width != src.width || target.height != src.height || grid < 1) return e;
  ErrorSink sink{&target, grid, &e, give_up_above, turned, {}};
  RasterMesh(src, src_knots, dst_knots, tris, count, grid, sink);
  return e;
}

namespace {

// FNV-1a over the six coordinates' bits. Equal places give equal keys
// (corners that compare equal with other bits, +0 and -0, are only measured
// again).
uint32_t CornersKey(const Knot& a, const Knot& b, const Knot& c) {
  const float v[6] = {a.x, a.y, b.x, b.y, c.x, c.y};
  uint32_t h = 2166136261u;
  for (float f : v) {
    uint32_t bits;
    std::memcpy(&bits, &f, sizeof bits);
    h = (h ^ bits) * 16777619u;
  }
  return h;
}

}  // namespace

void MeshErrorMemo::Reset(size_t triangles) {
  slots_.resize(triangles);
  for (Slot& s : slots_) s.count = s.next = 0;  // the entries are left: only counted ones are read
}

WarpError MeshErrorMemo::Measure(const Image& src, const std::vector<Knot>& src_knots,
                                 const std::vector<Knot>& dst_knots, const std::vector<Triangle>& mesh,
                                 const std::vector<uint32_t>& ids, const FrameView& target, int grid,
                                 uint64_t give_up_above, TurnedTriangles turned) {
  WarpError total;
  const size_t n = dst_knots.size();
  for (const uint32_t id : ids) {
    if (id >= mesh.size()) continue;  // no such triangle: nothing drawn
    const Triangle& tri = mesh[id];
    if (id >= slots_.size() || tri.a >= n || tri.b >= n || tri.c >= n) {
      const WarpError e = MeasureWarpError(src, src_knots, dst_knots, &tri, 1, target, grid, UINT64_MAX, turned);  // not remembered
      total.sum += e.sum, total.samples += e.samples;
    } else {
      Slot& slot = slots_[id];
      const Knot &a = dst_knots[tri.a], &b = dst_knots[tri.b], &c = dst_knots[tri.c];
      const uint32_t key = CornersKey(a, b, c);
      const Entry* hit = nullptr;
      for (int i = 0; i < slot.count && !hit; ++i) {
        const Entry& en = slot.entry[i];
        if (slot.key[i] == key && en.a == a && en.b == b && en.c == c) hit = &en;
      }
      WarpError e;
      if (hit) {
        e = hit->error;
      } else {
        // What is left of the limit (the total is at most it, else the loop
        // ended): a measurement that stops is above it, and so is the total.
        const uint64_t left = give_up_above - total.sum;
        e = MeasureWarpError(src, src_knots, dst_knots, &tri, 1, target, grid, left, turned);
        if (e.sum <= left) {  // it did not stop: whole
          slot.key[slot.next] = key;
          slot.entry[slot.next] = Entry{a, b, c, e};
          slot.next = (slot.next + 1) % kEntries;
          slot.count = std::min(slot.count + 1, kEntries);
        }
      }
      total.sum += e.sum, total.samples += e.samples;
    }
    if (total.sum > give_up_above) break;
  }
  return total;
}

namespace {

// The references' sampler: (sx, sy) clamped into the picture, bilinear in
// double precision, rounded.
void ReferenceSample(const Image& src, double sx, double sy, uint8_t* out) {
  const int w = src.width, h = src.height;
  sx = std::clamp(sx, 0.0, w - 1.0), sy = std::clamp(sy, 0.0, h - 1.0);
  const int x0 = std::min(static_cast<int>(sx), w - 2), y0 = std::min(static_cast<int>(sy), h - 2);
  const double fx = sx - x0, fy = sy - y0;
  for (int c = 0; c < 3; ++c) {
    auto at = [&](int xx, int yy) { return double(src.row(yy)[xx * 3 + c]); };
    const double v = (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0)) +
                     fy * ((1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1));
    out[c] = static_cast<uint8_t>(std::lround(v));
  }
}

}  // namespace

void WarpMeshReference(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                       const std::vector<Triangle>& tris, Image* dst) {
  const int w = src.width, h = src.height;
  if (w < 2 || h < 2 || dst->width != w || dst->height != h) return;
  std::vector<TriangleSetup> setups;
  for (const Triangle& tri : tris) {
    TriangleSetup t;
    if (SetupTriangle(src_knots, dst_knots, tri, w, h, &t)) setups.push_back(t);
  }
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const TriangleSetup* owner = nullptr;
      for (const TriangleSetup& t : setups)
        if (Inside(t, x, y)) owner = &t;
      if (!owner) continue;
      ReferenceSample(src, owner->m[0] * x + owner->m[1] * y + owner->m[2],
                      owner->m[3] * x + owner->m[4] * y + owner->m[5], dst->row(y) + x * 3);
    }
  }
}

// ---------------------------------------------------------------------------
// Thin-plate-spline warp.

namespace {

// ln x for x >= 0 (finite at 0) to a few float ulps, branch-free so that
// the loops over lattice nodes vectorise: Cephes' logf, x = m 2^e with m in
// [sqrt(1/2), sqrt(2)) and a degree-8 polynomial in m - 1.
inline float KernelLog(float x) {
  uint32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  bits = bits < 0x00800000u ? 0x00800000u : bits;  // the smallest normal float: 0 and subnormals stay finite
  // m in [sqrt(1/2), sqrt(2)): take the exponent of 0.5, and of 1 where the
  // mantissa is below sqrt(1/2). Integer selects only, so the loop vectorises.
  const uint32_t low = (bits & 0x007FFFFFu) < 0x003504F3u ? 1u : 0u;
  const float e = float(int32_t(bits >> 23) - 126 - int32_t(low));
  bits = (bits & 0x007FFFFFu) | (0x3F000000u + (low << 23));
  float m;
  std::memcpy(&m, &bits, sizeof m);
  const float f = m - 1.0f;
  const float z = f * f;
  float y = 7.0376836292e-2f;
  y = y * f - 1.1514610310e-1f;
  y = y * f + 1.1676998740e-1f;
  y = y * f - 1.2420140846e-1f;
  y = y * f + 1.4249322787e-1f;
  y = y * f - 1.6668057665e-1f;
  y = y * f + 2.0000714765e-1f;
  y = y * f - 2.4999993993e-1f;
  y = y * f + 3.3333331174e-1f;
  y = y * f * z;
  y += -2.12194440e-4f * e;
  y -= 0.5f * z;
  return f + y + 0.693359375f * e;
}

// acc += sum_a w_a s_a ln s_a over the centres, for one row of lattice nodes
// (s_a the squared distance of node i to centre a): centres outside, nodes
// inside, so each centre's term is one vector loop. Built for AVX2 as well
// and chosen when the CPU has it; no contraction or reordering, so both
// builds give the same floats.
__attribute__((target_clones("avx2", "default"))) void AccumulateTpsRow(
    int cols, const float* ux, float uy, size_t centres, const float* cx, const float* cy, const float* wx,
    const float* wy, float* ax, float* ay) {
  for (size_t a = 0; a < centres; ++a) {
    const float dy = uy - cy[a], dy2 = dy * dy, cxa = cx[a], wxa = wx[a], wya = wy[a];
    for (int i = 0; i < cols; ++i) {
      const float dx = ux[i] - cxa;
      const float sq = dx * dx + dy2;
      const float g = sq * KernelLog(sq);
      ax[i] += wxa * g;
      ay[i] += wya * g;
    }
  }
}

// The spline of the displacement src - dst as a function of the destination
// position (the affine part then carries the identity exactly). Smoothing
// also makes two knots on one spot (a repaired knot on its neighbour) solvable.
Result<RbfModel> FitTps(const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots) {
  RbfSamples samples;
  samples.dims = 2, samples.outputs = 2;
  for (size_t i = 0; i < dst_knots.size(); ++i) {
    samples.x.push_back(dst_knots[i].x), samples.x.push_back(dst_knots[i].y);
    samples.y.push_back(double(src_knots[i].x) - dst_knots[i].x);
    samples.y.push_back(double(src_knots[i].y) - dst_knots[i].y);
  }
  RbfSettings settings;  // thin-plate spline with its linear term
  settings.lambda = kTpsSmoothing;
  return RbfModel::Fit(samples, settings);
}

}  // namespace

int TpsLatticeStep(int width, int height, size_t knots) {
  const double spacing = std::sqrt(double(width) * height / double(std::max<size_t>(knots, 1)));
  int step = 4;
  while (step < 16 && 2 * step <= spacing / 5) step *= 2;
  return step;
}

bool ComputeTpsField(const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, int width, int height,
                     int step, TpsField* field) {
  if (src_knots.size() != dst_knots.size() || src_knots.size() < 3 || width < 2 || height < 2 || step < 1) return false;
  TpsField f;
  f.width = width, f.height = height, f.step = step;
  for (int x = 0; x < width; x += step) f.xs.push_back(x);
  if (f.xs.back() != width - 1) f.xs.push_back(width - 1);
  for (int y = 0; y < height; y += step) f.ys.push_back(y);
  if (f.ys.back() != height - 1) f.ys.push_back(height - 1);
  const size_t cols = f.xs.size(), rows = f.ys.size();
  f.sx.resize(cols * rows);
  f.sy.resize(cols * rows);
  f.identity = src_knots == dst_knots;
  if (f.identity) {
    for (size_t j = 0; j < rows; ++j)
      for (size_t i = 0; i < cols; ++i) f.sx[j * cols + i] = float(f.xs[i]), f.sy[j * cols + i] = float(f.ys[j]);
    *field = std::move(f);
    return true;
  }
  auto fitted = FitTps(src_knots, dst_knots);
  if (!fitted.ok()) return false;
  const RbfModel& model = fitted.value();
  // In the model's scaled frame u = (p - offset) k the kernel sum is
  // sum_a w_a s_a ln(s_a) / 2 with s_a = |u - t_a|^2: floats, one pass per node.
  const size_t n = model.centre_count();
  std::vector<float> cx(n), cy(n), wx(n), wy(n);
  for (size_t a = 0; a < n; ++a) {
    cx[a] = float(model.scaled_centres()[a * 2]), cy[a] = float(model.scaled_centres()[a * 2 + 1]);
    wx[a] = float(0.5 * model.weights()[a * 2]), wy[a] = float(0.5 * model.weights()[a * 2 + 1]);
  }
  const double k = model.scale(), ox = model.offset()[0], oy = model.offset()[1];
  const std::vector<double>& poly = model.polynomial();  // rows: 1, u, v; two outputs each
  std::vector<float> ux(cols), ax(cols), ay(cols);
  for (size_t i = 0; i < cols; ++i) ux[i] = float((f.xs[i] - ox) * k);
  for (size_t j = 0; j < rows; ++j) {
    const float uy = float((f.ys[j] - oy) * k);
    std::fill(ax.begin(), ax.end(), 0.0f);
    std::fill(ay.begin(), ay.end(), 0.0f);
    AccumulateTpsRow(int(cols), ux.data(), uy, n, cx.data(), cy.data(), wx.data(), wy.data(), ax.data(), ay.data());
    for (size_t i = 0; i < cols; ++i) {
      const double dx = poly[0] + poly[2] * ux[i] + poly[4] * uy + ax[i];
      const double dy = poly[1] + poly[3] * ux[i] + poly[5] * uy + ay[i];
      f.sx[j * cols + i] = float(f.xs[i] + dx);
      f.sy[j * cols + i] = float(f.ys[j] + dy);
    }
  }
  *field = std::move(f);
  return true;
}

void WarpTpsField(const Image& src, const TpsField& field, Image* dst, int grid) {
  const int w = src.width, h = src.height;
  if (w < 2 || h < 2 || dst->width != w || dst->height != h || field.width != w || field.height != h || grid < 1)
    return;
  ImageSink sink{dst, grid, {}};
  const GridRounder rounder(grid);
  if (field.identity) {
    for (int y = 0; y < h; y += grid) CopySpan(src, y, 0, w - 1, rounder, sink);
    return;
  }
  const size_t cols = field.xs.size(), rows = field.ys.size();
  std::vector<double> lx(cols), ly(cols);  // the field along row y at the lattice columns
  for (size_t j = 0; j < rows; ++j) {
    const int y0 = field.ys[j];
    const int y_end = j + 1 < rows ? field.ys[j + 1] : y0 + 1;  // the last lattice row draws itself only
    const size_t jn = j + 1 < rows ? j + 1 : j;
    const double dy = std::max(1, (j + 1 < rows ? field.ys[j + 1] : y0 + 1) - y0);
    for (int y = y0 + (grid - y0 % grid) % grid; y < y_end; y += grid) {
      const double fy = (y - y0) / dy;
      for (size_t i = 0; i < cols; ++i) {
        lx[i] = field.sx[j * cols + i] + fy * (double(field.sx[jn * cols + i]) - field.sx[j * cols + i]);
        ly[i] = field.sy[j * cols + i] + fy * (double(field.sy[jn * cols + i]) - field.sy[j * cols + i]);
      }
      for (size_t i = 0; i < cols; ++i) {
        const int x0 = field.xs[i];
        const int x_last = i + 1 < cols ? field.xs[i + 1] - 1 : x0;
        const size_t in = i + 1 < cols ? i + 1 : i;
        const double dx = std::max(1, (i + 1 < cols ? field.xs[i + 1] : x0 + 1) - x0);
        const double stx = (lx[in] - lx[i]) / dx, sty = (ly[in] - ly[i]) / dx;
        const int first = x0 + (grid - x0 % grid) % grid;
        if (first > x_last) continue;
        const double fsx = std::clamp(lx[i] + stx * (first - x0), -2.0 * w, 3.0 * w);
        const double fsy = std::clamp(ly[i] + sty * (first - x0), -2.0 * h, 3.0 * h);
        DrawSpan(src, y, first, x_last, rounder, ToFixed(fsx),
                 ToFixed(fsy),
                 ToFixed(stx * grid),
                 ToFixed(sty * grid), sink);
      }
    }
  }
}

bool WarpTps(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, Image* dst,
             int grid) {
  TpsField field;
  if (!ComputeTpsField(src_knots, dst_knots, src.width, src.height,
                       TpsLatticeStep(src.width, src.height, dst_knots.size()), &field))
    return false;
  WarpTpsField(src, field, dst, grid);
  return true;
}

bool WarpTpsReference(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                      Image* dst) {
  const int w = src.width, h = src.height;
  if (w < 2 || h < 2 || dst->width != w || dst->height != h || src_knots.size() != dst_knots.size()) return false;
  auto model = FitTps(src_knots, dst_knots);
  if (!model.ok()) return false;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double p[2] = {double(x), double(y)};
      double d[2];
      model->Evaluate(p, d);
      ReferenceSample(src, x + d[0], y + d[1], dst->row(y) + x * 3);
    }
  return true;
}

}  // namespace knotcast
