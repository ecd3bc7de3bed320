#include "warp.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

#include "knotcast/rbf.h"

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

// Source positions step in 32.32 fixed point: no visible drift along even
// the widest row; the sampler uses the top 16 fractional bits.
constexpr double kFixedOne = 4294967296.0;

// Draws pixels first, first + grid, ... <= last of row y, whose source
// positions start at (sx, sy) and step by (gsx, gsy) per drawn pixel (32.32
// fixed point), calling out(x, y, pixel) with the bilinear sample of `src`.
template <typename Out>
inline void DrawSpan(const Image& src, int y, int first, int last, int grid, int64_t sx, int64_t sy, int64_t gsx,
                     int64_t gsy, Out& out) {
  if (first > last) return;
  const int w = src.width, h = src.height;
  const int stride = w * 3;
  const int32_t xmax = ((w - 1) << 16) - 1;  // keeps x0 + 1 inside the row
  const int32_t ymax = ((h - 1) << 16) - 1;
  const uint8_t* s = src.pixels.data();
  uint8_t pixel[3];
  // The source position is linear along the span: when both ends are
  // inside the picture every pixel is, and the clamps can go.
  const int steps = (last - first) / grid;
  const int64_t ex = sx + int64_t(steps) * gsx, ey = sy + int64_t(steps) * gsy;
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
    for (int x = first; x <= last; x += grid, sx += gsx, sy += gsy) {
      sample(static_cast<int32_t>(sx >> 16), static_cast<int32_t>(sy >> 16));
      out(x, y, pixel);
    }
  } else {
    for (int x = first; x <= last; x += grid, sx += gsx, sy += gsy) {
      sample(static_cast<int32_t>(std::clamp<int64_t>(sx >> 16, 0, xmax)),
             static_cast<int32_t>(std::clamp<int64_t>(sy >> 16, 0, ymax)));
      out(x, y, pixel);
    }
  }
}

// Rasterises each triangle once (top-left rule) and calls
// out(x, y, pixel) with the bilinear sample of `src` for every pixel whose x
// and y are multiples of `grid`.
template <typename Out>
void RasterMesh(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                const std::vector<Triangle>& tris, int grid, Out&& out) {
  const int w = src.width, h = src.height;
  TriangleSetup t;
  for (const Triangle& tri : tris) {
    if (!SetupTriangle(src_knots, dst_knots, tri, w, h, &t)) continue;
    constexpr double kOne = kFixedOne;
    const int64_t dsx = static_cast<int64_t>(std::llround(t.m[0] * kOne));
    const int64_t dsy = static_cast<int64_t>(std::llround(t.m[3] * kOne));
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
      DrawSpan(src, y, first, hi, grid, sx, sy, dsx * grid, dsy * grid, out);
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

// ---------------------------------------------------------------------------
// Thin-plate-spline warp.

namespace {

// ln x for x > 0 to about 2e-6, in plain arithmetic the compiler vectorises:
// x = m 2^e with m in [1, 2), ln m = 2 atanh((m - 1) / (m + 1)) by its series.
inline float FastLog(float x) {
  uint32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  const float e = float(int32_t(bits >> 23) - 127);
  bits = (bits & 0x7FFFFFu) | 0x3F800000u;
  float m;
  std::memcpy(&m, &bits, sizeof m);
  const float t = (m - 1.0f) / (m + 1.0f), t2 = t * t;
  const float series = t * (2.0f + t2 * (0.6666667f + t2 * (0.4f + t2 * (0.2857143f + t2 * 0.2222222f))));
  return e * 0.69314718f + series;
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
  f.identity = true;
  for (size_t i = 0; i < src_knots.size() && f.identity; ++i)
    f.identity = src_knots[i].x == dst_knots[i].x && src_knots[i].y == dst_knots[i].y;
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
  for (size_t j = 0; j < rows; ++j) {
    const float uy = float((f.ys[j] - oy) * k);
    for (size_t i = 0; i < cols; ++i) {
      const float ux = float((f.xs[i] - ox) * k);
      float ax = 0, ay = 0;
      for (size_t a = 0; a < n; ++a) {
        const float dx = ux - cx[a], dy = uy - cy[a];
        const float sq = dx * dx + dy * dy;
        const float g = sq > 0 ? sq * FastLog(sq) : 0.0f;
        ax += wx[a] * g;
        ay += wy[a] * g;
      }
      const double dx = poly[0] + poly[2] * ux + poly[4] * uy + ax;
      const double dy = poly[1] + poly[3] * ux + poly[5] * uy + ay;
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
  auto put = [dst](int x, int y, const uint8_t* p) {
    uint8_t* o = dst->row(y) + x * 3;
    o[0] = p[0], o[1] = p[1], o[2] = p[2];
  };
  if (field.identity) {
    for (int y = 0; y < h; y += grid)
      for (int x = 0; x < w; x += grid) put(x, y, src.row(y) + x * 3);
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
        DrawSpan(src, y, first, x_last, grid, static_cast<int64_t>(std::llround(fsx * kFixedOne)),
                 static_cast<int64_t>(std::llround(fsy * kFixedOne)),
                 static_cast<int64_t>(std::llround(stx * grid * kFixedOne)),
                 static_cast<int64_t>(std::llround(sty * grid * kFixedOne)), put);
      }
    }
  }
}

bool WarpTps(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, Image* dst,
             int grid) {
  TpsField field;
  if (!ComputeTpsField(src_knots, dst_knots, src.width, src.height, kTpsLatticeStep, &field)) return false;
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
      const double sx = std::clamp(x + d[0], 0.0, w - 1.0), sy = std::clamp(y + d[1], 0.0, h - 1.0);
      const int x0 = std::min(static_cast<int>(sx), w - 2), y0 = std::min(static_cast<int>(sy), h - 2);
      const double fx = sx - x0, fy = sy - y0;
      for (int c = 0; c < 3; ++c) {
        auto at = [&](int xx, int yy) { return double(src.row(yy)[xx * 3 + c]); };
        const double v = (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0)) +
                         fy * ((1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1));
        dst->row(y)[x * 3 + c] = static_cast<uint8_t>(std::lround(v));
      }
    }
  return true;
}

}  // namespace knotcast
