#include "warp.h"

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace knotcast {
namespace {

// One edge a->b of a positively oriented triangle: inside is A*x + B*y + C > 0.
// C = a.x*b.y - a.y*b.x, so the same edge seen from the neighbouring triangle
// (b->a) has exactly the negated coefficients and the two triangles split the
// pixels on it between them without gap or overlap.
struct Edge {
  double A, B, C;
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
void RowSpan(const TriangleSetup& t, int y, int width, int* lo, int* hi) {
  double xlo = -1, xhi = width;  // inclusive lower bound, exclusive upper bound
  for (const Edge& e : t.e) {
    const double k = e.B * y + e.C;
    if (e.A > 0) {
      xlo = std::max(xlo, -k / e.A);  // x >= t
    } else if (e.A < 0) {
      xhi = std::min(xhi, -k / e.A);  // x < t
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

// Rasterises each triangle once (top-left rule) and calls
// out(x, y, pixel) with the bilinear sample of `src` for every pixel whose x
// and y are multiples of `grid`.
template <typename Out>
void RasterMesh(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                const std::vector<Triangle>& tris, int grid, Out&& out) {
  const int w = src.width, h = src.height;
  const int stride = w * 3;
  const int32_t xmax = ((w - 1) << 16) - 1;  // keeps x0 + 1 inside the row
  const int32_t ymax = ((h - 1) << 16) - 1;
  const uint8_t* s = src.pixels.data();
  TriangleSetup t;
  uint8_t pixel[3];
  for (const Triangle& tri : tris) {
    if (!SetupTriangle(src_knots, dst_knots, tri, w, h, &t)) continue;
    // Source positions step in 32.32 fixed point: no visible drift along even
    // the widest row; the sampler uses the top 16 fractional bits.
    constexpr double kOne = 4294967296.0;
    const int64_t dsx = static_cast<int64_t>(std::llround(t.m[0] * kOne));
    const int64_t dsy = static_cast<int64_t>(std::llround(t.m[3] * kOne));
    const int64_t gsx = dsx * grid, gsy = dsy * grid;
    for (int y = t.ymin + (grid - t.ymin % grid) % grid; y <= t.ymax; y += grid) {
      int lo, hi;
      RowSpan(t, y, w, &lo, &hi);
      if (lo > hi) continue;
      double fsx = t.m[0] * lo + t.m[1] * y + t.m[2];
      double fsy = t.m[3] * lo + t.m[4] * y + t.m[5];
      fsx = std::clamp(fsx, -2.0 * w, 3.0 * w);  // keeps the fixed-point values in range
      fsy = std::clamp(fsy, -2.0 * h, 3.0 * h);
      int64_t sx = static_cast<int64_t>(std::llround(fsx * kOne));
      int64_t sy = static_cast<int64_t>(std::llround(fsy * kOne));
      const int first = lo + (grid - lo % grid) % grid;  // the same start value, advanced exactly
      sx += (first - lo) * dsx;
      sy += (first - lo) * dsy;
      if (first > hi) continue;
      // The source position is linear along the span: when both ends are
      // inside the picture every pixel is, and the clamps can go.
      const int last = first + (hi - first) / grid * grid;
      const int64_t ex = sx + int64_t(last - first) / grid * gsx, ey = sy + int64_t(last - first) / grid * gsy;
      const bool inside = std::min(sx, ex) >= 0 && std::max(sx, ex) >> 16 <= xmax && std::min(sy, ey) >= 0 &&
                          std::max(sy, ey) >> 16 <= ymax;
      auto sample = [&](int32_t cx, int32_t cy) {
        const int x0 = cx >> 16, y0 = cy >> 16;
        // 12-bit weights: 255 * 4096 * 4096 plus the rounding still fits 32 bits unsigned.
        const uint32_t fx = (cx >> 4) & 0xFFF, fy = (cy >> 4) & 0xFFF;
        const uint8_t* p = s + y0 * stride + x0 * 3;
        const uint8_t* q = p + stride;
        for (int c = 0; c < 3; ++c) {
          const uint32_t top = p[c] * (4096 - fx) + p[c + 3] * fx;
          const uint32_t bot = q[c] * (4096 - fx) + q[c + 3] * fx;
          pixel[c] = static_cast<uint8_t>((top * (4096 - fy) + bot * fy + (1u << 23)) >> 24);
        }
      };
      if (inside) {
        for (int x = first; x <= hi; x += grid, sx += gsx, sy += gsy) {
          sample(static_cast<int32_t>(sx >> 16), static_cast<int32_t>(sy >> 16));
          out(x, y, pixel);
        }
      } else {
        for (int x = first; x <= hi; x += grid, sx += gsx, sy += gsy) {
          sample(static_cast<int32_t>(std::clamp<int64_t>(sx >> 16, 0, xmax)),
                 static_cast<int32_t>(std::clamp<int64_t>(sy >> 16, 0, ymax)));
          out(x, y, pixel);
        }
      }
    }
  }
}

}  // namespace

void WarpMesh(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
              const std::vector<Triangle>& tris, Image* dst, int grid) {
  if (src.width < 2 || src.height < 2 || dst->width != src.width || dst->height != src.height || grid < 1) return;
  RasterMesh(src, src_knots, dst_knots, tris, grid, [dst](int x, int y, const uint8_t* p) {
    uint8_t* o = dst->row(y) + x * 3;
    o[0] = p[0], o[1] = p[1], o[2] = p[2];
  });
}

WarpError MeasureWarpError(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                           const std::vector<Triangle>& tris, const FrameView& target, int grid) {
  WarpError e;
  if (src.width < 2 || src.height < 2 || target.width != src.width || target.height != src.height || grid < 1) return e;
  RasterMesh(src, src_knots, dst_knots, tris, grid, [&](int x, int y, const uint8_t* p) {
    const uint8_t* q = target.data + y * target.stride + x * 3;
    e.sum += std::abs(p[0] - q[0]) + std::abs(p[1] - q[1]) + std::abs(p[2] - q[2]);
    e.samples += 3;
  });
  return e;
}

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
      const double sx = std::clamp(owner->m[0] * x + owner->m[1] * y + owner->m[2], 0.0, w - 1.0);
      const double sy = std::clamp(owner->m[3] * x + owner->m[4] * y + owner->m[5], 0.0, h - 1.0);
      const int x0 = std::min(static_cast<int>(sx), w - 2), y0 = std::min(static_cast<int>(sy), h - 2);
      const double fx = sx - x0, fy = sy - y0;
      for (int c = 0; c < 3; ++c) {
        auto at = [&](int xx, int yy) { return double(src.row(yy)[xx * 3 + c]); };
        const double v = (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0)) +
                         fy * ((1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1));
        dst->row(y)[x * 3 + c] = static_cast<uint8_t>(std::lround(v));
      }
    }
  }
}

}  // namespace knotcast
