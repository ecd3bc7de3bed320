#include "wire_models.h"

#include <cmath>

#include <opencv2/imgproc.hpp>

namespace knotcast::demo {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kHeadA = 0.75, kHeadB = 1.0, kHeadC = 0.8;  // ellipsoid semi-axes: x, y (down), z (to the camera)
constexpr int kRingKnots = 16;
constexpr double kRim = 0.92;  // the outline ring, as a share of the ellipsoid's half-axes

struct Point3 {
  double x, y, z;
};

double Lerp(double a, double b, double t) { return a + (b - a) * t; }

// A point on the face: on the ellipsoid's front surface, `out` further out.
Point3 OnFace(double x, double y, double out = 0) {
  const double r = 1 - (x * x) / (kHeadA * kHeadA) - (y * y) / (kHeadB * kHeadB);
  return {x, y, kHeadC * std::sqrt(std::max(0.0, r)) + out};
}

std::vector<Point3> HeadPoints(double e) {
  std::vector<Point3> p;
  // The face's outline: a ring of vertices on the front surface near its
  // rim, fixed on the head like every other vertex (a wire-frame mask).
  for (int i = 0; i < kRingKnots; ++i) {
    const double phi = 2 * kPi * i / kRingKnots;
    p.push_back(OnFace(kRim * kHeadA * std::cos(phi), kRim * kHeadB * std::sin(phi)));
  }
  for (int side : {-1, 1}) {  // eyes: outer corner, top, inner corner, bottom
    const double cx = side * 0.3, cy = -0.12;
    const double hw = Lerp(0.14, 0.12, e), hh = Lerp(0.09, 0.03, e);
    p.push_back(OnFace(cx + side * hw, cy));
    p.push_back(OnFace(cx, cy - hh));
    p.push_back(OnFace(cx - side * hw, cy));
    p.push_back(OnFace(cx, cy + hh));
  }
  for (int side : {-1, 1}) {  // brows: inner, middle, outer
    p.push_back(OnFace(side * 0.18, Lerp(-0.40, -0.22, e)));
    p.push_back(OnFace(side * 0.30, Lerp(-0.46, -0.30, e)));
    p.push_back(OnFace(side * 0.43, Lerp(-0.40, -0.36, e)));
  }
  p.push_back(OnFace(0, -0.10));        // nose: bridge, tip, base left and right
  p.push_back(OnFace(0, 0.15, 0.22));
  p.push_back(OnFace(-0.10, 0.22, 0.05));
  p.push_back(OnFace(0.10, 0.22, 0.05));
  const double hw = Lerp(0.12, 0.26, e), yc = Lerp(0.50, 0.56, e);  // mouth
  const double up = Lerp(-0.10, -0.015, e), down = Lerp(0.14, 0.02, e);
  p.push_back(OnFace(-hw, yc));
  p.push_back(OnFace(-hw / 2, 0.48 + up));
  p.push_back(OnFace(hw / 2, 0.48 + up));
  p.push_back(OnFace(hw, yc));
  p.push_back(OnFace(hw / 2, 0.48 + down));
  p.push_back(OnFace(-hw / 2, 0.48 + down));
  return p;
}

void Loop(WireEdges* e, int first, int n) {
  for (int i = 0; i < n; ++i) e->push_back({first + i, first + (i + 1) % n});
}

}  // namespace

std::vector<Knot> HeadKnots(double rotation_deg, double expression, const HeadCamera& camera) {
  const double th = rotation_deg * kPi / 180, c = std::cos(th), s = std::sin(th);
  std::vector<Knot> k;
  for (const Point3& p : HeadPoints(expression)) {
    const double x = p.x * c + p.z * s, z = -p.x * s + p.z * c;
    const double depth = camera.distance - z;
    k.push_back({float(camera.width * 0.5 + camera.focal * x / depth),
                 float(camera.height * 0.5 + camera.focal * p.y / depth)});
  }
  return k;
}

const WireEdges& HeadEdges() {
  static const WireEdges edges = [] {
    WireEdges e;
    Loop(&e, 0, kRingKnots);
    Loop(&e, kRingKnots, 4);
    Loop(&e, kRingKnots + 4, 4);
    const int brows = kRingKnots + 8;
    e.insert(e.end(), {{brows, brows + 1}, {brows + 1, brows + 2}, {brows + 3, brows + 4}, {brows + 4, brows + 5}});
    const int nose = brows + 6;
    e.insert(e.end(), {{nose, nose + 1}, {nose + 1, nose + 2}, {nose + 1, nose + 3}, {nose + 2, nose + 3}});
    Loop(&e, nose + 4, 6);
    return e;
  }();
  return edges;
}

double HeadSize(const HeadCamera& camera) { return 2 * kHeadB * camera.focal / camera.distance; }

std::vector<Knot> CubeKnots(const std::array<double, 3>& from, const CubeCamera& camera) {
  const double n = std::sqrt(from[0] * from[0] + from[1] * from[1] + from[2] * from[2]);
  const double d[3] = {from[0] / n, from[1] / n, from[2] / n};
  const double fwd[3] = {-d[0], -d[1], -d[2]};
  // Up is the y axis, except looking along it (roll is then arbitrary).
  double up[3] = {0, 1, 0};
  if (std::abs(d[1]) > 0.999) up[0] = 1, up[1] = 0;
  double right[3] = {fwd[1] * up[2] - fwd[2] * up[1], fwd[2] * up[0] - fwd[0] * up[2], fwd[0] * up[1] - fwd[1] * up[0]};
  const double rn = std::sqrt(right[0] * right[0] + right[1] * right[1] + right[2] * right[2]);
  for (double& v : right) v /= rn;
  const double tu[3] = {right[1] * fwd[2] - right[2] * fwd[1], right[2] * fwd[0] - right[0] * fwd[2],
                        right[0] * fwd[1] - right[1] * fwd[0]};
  std::vector<Knot> k;
  for (int i = 0; i < 8; ++i) {
    const double X[3] = {i & 1 ? 1.0 : -1.0, i & 2 ? 1.0 : -1.0, i & 4 ? 1.0 : -1.0};
    const double rel[3] = {X[0] - camera.distance * d[0], X[1] - camera.distance * d[1], X[2] - camera.distance * d[2]};
    const double x = rel[0] * right[0] + rel[1] * right[1] + rel[2] * right[2];
    const double y = -(rel[0] * tu[0] + rel[1] * tu[1] + rel[2] * tu[2]);
    const double z = rel[0] * fwd[0] + rel[1] * fwd[1] + rel[2] * fwd[2];
    k.push_back({float(camera.size * 0.5 + camera.focal * x / z), float(camera.size * 0.5 + camera.focal * y / z)});
  }
  return k;
}

const WireEdges& CubeEdges() {
  static const WireEdges edges = [] {
    WireEdges e;
    for (int i = 0; i < 8; ++i)
      for (int bit : {1, 2, 4})
        if (!(i & bit)) e.push_back({i, i | bit});
    return e;
  }();
  return edges;
}

Image DrawWire(const std::vector<Knot>& knots, const WireEdges& edges, int width, int height, int thickness) {
  Image out(width, height);
  cv::Mat m(height, width, CV_8UC3, out.pixels.data());
  constexpr int kShift = 4;  // 1/16 pixel end points
  auto pt = [&](const Knot& k) { return cv::Point(int(std::lround(k.x * 16)), int(std::lround(k.y * 16))); };
  for (const auto& [a, b] : edges) {
    if (a < 0 || b < 0 || size_t(a) >= knots.size() || size_t(b) >= knots.size()) continue;
    cv::line(m, pt(knots[a]), pt(knots[b]), cv::Scalar(255, 255, 255), thickness, cv::LINE_AA, kShift);
  }
  return out;
}

std::vector<std::array<double, 3>> SphereDirections(int n) {
  std::vector<std::array<double, 3>> d;
  const double golden = kPi * (3 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double y = 1 - (i + 0.5) * 2.0 / n, r = std::sqrt(1 - y * y), phi = golden * i;
    d.push_back({r * std::cos(phi), y, r * std::sin(phi)});
  }
  return d;
}

}  // namespace knotcast::demo
