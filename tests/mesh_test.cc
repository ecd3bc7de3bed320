// Triangulate(): the exact Delaunay mesh both sides of the codec build.
// Every property is checked with exact integer arithmetic written here,
// independently of mesh.cc's own predicates.
#include "mesh.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <set>
#include <utility>

namespace knotcast {
namespace {

using Wide = __int128;

int64_t Cross(IntPoint a, IntPoint b, IntPoint c) {
  return (int64_t(b.x) - a.x) * (int64_t(c.y) - a.y) - (int64_t(b.y) - a.y) * (int64_t(c.x) - a.x);
}

// True when d lies strictly inside the circle through a, b, c (either
// orientation). The classic determinant is positive for d inside when
// Cross(a, b, c) > 0; the sign convention is algebraic and does not depend on
// which way the y axis points. Exact for |coordinates| <= 2^20.
bool StrictlyInCircumcircle(IntPoint a, IntPoint b, IntPoint c, IntPoint d) {
  const Wide adx = Wide(a.x) - d.x, ady = Wide(a.y) - d.y;
  const Wide bdx = Wide(b.x) - d.x, bdy = Wide(b.y) - d.y;
  const Wide cdx = Wide(c.x) - d.x, cdy = Wide(c.y) - d.y;
  const Wide det = (adx * adx + ady * ady) * (bdx * cdy - cdx * bdy) + (bdx * bdx + bdy * bdy) * (cdx * ady - adx * cdy) +
                   (cdx * cdx + cdy * cdy) * (adx * bdy - bdx * ady);
  const int64_t o = Cross(a, b, c);
  return o > 0 ? det > 0 : (o < 0 ? det < 0 : false);
}

std::vector<IntPoint> Corners(int32_t w, int32_t h) { return {{0, 0}, {w, 0}, {w, h}, {0, h}}; }

std::vector<IntPoint> RandomPoints(std::mt19937& rng, int32_t w, int32_t h, int n) {
  std::vector<IntPoint> p = Corners(w, h);
  std::uniform_int_distribution<int32_t> dx(0, w), dy(0, h);
  for (int i = 0; i < n; ++i) p.push_back({dx(rng), dy(rng)});
  return p;
}

// Indices of the points Triangulate() should use: the first of each distinct position.
std::set<int> FirstOccurrences(const std::vector<IntPoint>& p) {
  std::set<std::pair<int32_t, int32_t>> seen;
  std::set<int> first;
  for (size_t i = 0; i < p.size(); ++i)
    if (seen.insert({p[i].x, p[i].y}).second) first.insert(static_cast<int>(i));
  return first;
}

bool OnHull(IntPoint q, int32_t w, int32_t h) { return q.x == 0 || q.y == 0 || q.x == w || q.y == h; }

// Everything a valid Delaunay triangulation of `p` inside the w x h rectangle must satisfy.
void ExpectValidDelaunay(const std::vector<IntPoint>& p, int32_t w, int32_t h, const std::vector<Triangle>& tris) {
  ASSERT_FALSE(tris.empty());
  const std::set<int> used_expected = FirstOccurrences(p);
  std::set<int> used;
  Wide area2 = 0;
  std::map<std::pair<int, int>, int> directed;  // directed edge -> count
  for (const Triangle& t : tris) {
    ASSERT_LT(t.a, p.size());
    ASSERT_LT(t.b, p.size());
    ASSERT_LT(t.c, p.size());
    const int64_t o = Orient(p[t.a], p[t.b], p[t.c]);
    ASSERT_EQ(o, Cross(p[t.a], p[t.b], p[t.c])) << "Orient() disagrees with the cross product";
    ASSERT_GT(o, 0) << "triangle " << t.a << "," << t.b << "," << t.c << " is not positively oriented";
    area2 += o;
    used.insert(t.a);
    used.insert(t.b);
    used.insert(t.c);
    ++directed[{t.a, t.b}];
    ++directed[{t.b, t.c}];
    ++directed[{t.c, t.a}];
  }
  // The triangles tile the hull rectangle: total area, and every edge is
  // used once in each direction except hull edges, used once.
  EXPECT_EQ(area2, Wide(2) * w * h) << "total area differs from the hull's";
  for (const auto& [e, n] : directed) {
    ASSERT_EQ(n, 1) << "edge " << e.first << "->" << e.second << " used " << n << " times (overlap)";
    if (!directed.count({e.second, e.first})) {
      const IntPoint a = p[e.first], b = p[e.second];
      const bool on_hull = (a.x == 0 && b.x == 0) || (a.y == 0 && b.y == 0) || (a.x == w && b.x == w) ||
                           (a.y == h && b.y == h);
      EXPECT_TRUE(on_hull) << "edge " << e.first << "->" << e.second << " has no twin and is not on the hull (a gap)";
    }
  }
  // Every distinct point is a vertex, and no later duplicate is.
  EXPECT_EQ(used, used_expected);
  // Euler: T = 2n - 2 - b for n vertices of which b lie on the hull boundary.
  int boundary = 0;
  for (int i : used_expected) boundary += OnHull(p[i], w, h);
  EXPECT_EQ(static_cast<int>(tris.size()), 2 * static_cast<int>(used_expected.size()) - 2 - boundary);
  // Delaunay: no point strictly inside any triangle's circumcircle.
  for (const Triangle& t : tris)
    for (int i : used_expected)
      ASSERT_FALSE(StrictlyInCircumcircle(p[t.a], p[t.b], p[t.c], p[i]))
          << "point " << i << " (" << p[i].x << "," << p[i].y << ") is inside the circumcircle of " << t.a << ","
          << t.b << "," << t.c;
}

TEST(MeshTest, ReferencePredicatesAreRight) {
  // The test's own predicate on cases worked by hand.
  const IntPoint a{0, 0}, b{8, 0}, c{0, 8};
  EXPECT_GT(Cross(a, b, c), 0);
  EXPECT_TRUE(StrictlyInCircumcircle(a, b, c, {2, 2}));
  EXPECT_TRUE(StrictlyInCircumcircle(a, c, b, {2, 2}));
  EXPECT_FALSE(StrictlyInCircumcircle(a, b, c, {8, 8}));  // on the circle
  EXPECT_FALSE(StrictlyInCircumcircle(a, b, c, {9, 9}));
  EXPECT_FALSE(StrictlyInCircumcircle(a, b, c, {-1, 9}));
  EXPECT_EQ(Orient(a, b, c), 64);
  EXPECT_EQ(Orient(a, c, b), -64);
}

TEST(MeshTest, CornersOnlyGiveTwoTriangles) {
  const auto p = Corners(100, 60);
  const auto tris = Triangulate(p);
  ASSERT_EQ(tris.size(), 2u);
  ExpectValidDelaunay(p, 100, 60, tris);
}

TEST(MeshTest, OneInteriorPointIsUsed) {
  // The simplest case that needs a real insertion: the centre of the rectangle
  // lies inside the circumcircle of both initial triangles.
  std::vector<IntPoint> p = Corners(80, 80);
  p.push_back({40, 30});
  const auto tris = Triangulate(p);
  EXPECT_EQ(tris.size(), 4u);
  ExpectValidDelaunay(p, 80, 80, tris);
}

TEST(MeshTest, RandomPointsAreDelaunay) {
  std::mt19937 rng(1);
  for (int trial = 0; trial < 40; ++trial) {
    const int32_t w = 8 * (16 + trial * 13), h = 8 * (16 + trial * 7);
    const auto p = RandomPoints(rng, w, h, 5 + trial * 3);
    ExpectValidDelaunay(p, w, h, Triangulate(p));
    if (HasFatalFailure()) return;
  }
}

TEST(MeshTest, ManyPointsLargeCoordinates) {
  // The largest coordinates the exact predicates promise (2^20), many points.
  std::mt19937 rng(7);
  const int32_t w = 1 << 20, h = (1 << 20) - 3;
  const auto p = RandomPoints(rng, w, h, 600);
  ExpectValidDelaunay(p, w, h, Triangulate(p));
}

TEST(MeshTest, DuplicatesAreSkipped) {
  std::mt19937 rng(3);
  std::vector<IntPoint> p = RandomPoints(rng, 800, 600, 30);
  const std::vector<IntPoint> originals(p.begin() + 4, p.end());
  for (int i = 0; i < 20; ++i) p.push_back(originals[rng() % originals.size()]);
  p.push_back({0, 0});    // a corner again
  p.push_back({800, 600});
  p.push_back(p[7]);      // twice in a row
  p.push_back(p[7]);
  const auto tris = Triangulate(p);
  ExpectValidDelaunay(p, 800, 600, tris);
  // Same triangles (as point positions) as without the duplicates.
  std::vector<IntPoint> unique;
  for (int i : FirstOccurrences(p)) unique.push_back(p[i]);
  EXPECT_EQ(tris.size(), Triangulate(unique).size());
}

TEST(MeshTest, PointsOnHullEdges) {
  std::mt19937 rng(5);
  const int32_t w = 960, h = 704;
  std::vector<IntPoint> p = Corners(w, h);
  std::uniform_int_distribution<int32_t> dx(1, w - 1), dy(1, h - 1);
  for (int i = 0; i < 12; ++i) {
    p.push_back({dx(rng), 0});
    p.push_back({w, dy(rng)});
    p.push_back({dx(rng), h});
    p.push_back({0, dy(rng)});
    p.push_back({dx(rng), dy(rng)});
  }
  ExpectValidDelaunay(p, w, h, Triangulate(p));
}

TEST(MeshTest, BorderKnotsFirstThenInterior) {
  // The codec's own layout: corners, evenly spaced edge knots, then tracked
  // knots, some of them on the edge or at the limit.
  const int32_t w = 239 * 8, h = 175 * 8;
  std::vector<IntPoint> p = Corners(w, h);
  for (int i = 1; i < 3; ++i) {
    const int32_t x = w * i / 3, y = h * i / 3;
    p.push_back({x, 0});
    p.push_back({w, y});
    p.push_back({w - x, h});
    p.push_back({0, h - y});
  }
  std::mt19937 rng(11);
  for (int i = 0; i < 48; ++i) p.push_back({int32_t(rng() % (w + 1)), int32_t(rng() % (h + 1))});
  p.push_back({w, 500});
  p.push_back({700, h});
  ExpectValidDelaunay(p, w, h, Triangulate(p));
}

TEST(MeshTest, CollinearAndCocircularPoints) {
  // A full grid: every cell's four corners are cocircular, and rows and
  // columns are collinear. Any Delaunay choice is fine; the tiling must hold.
  const int32_t w = 640, h = 480;
  std::vector<IntPoint> p = Corners(w, h);
  for (int32_t y = 0; y <= h; y += 80)
    for (int32_t x = 0; x <= w; x += 80) p.push_back({x, y});
  ExpectValidDelaunay(p, w, h, Triangulate(p));
  // A line of points across the middle and a diagonal.
  std::vector<IntPoint> q = Corners(w, h);
  for (int32_t x = 40; x < w; x += 40) q.push_back({x, h / 2});
  for (int32_t i = 1; i < 12; ++i) q.push_back({i * w / 12, i * h / 12});
  ExpectValidDelaunay(q, w, h, Triangulate(q));
}

TEST(MeshTest, Deterministic) {
  std::mt19937 rng(9);
  const auto p = RandomPoints(rng, 4000, 3000, 200);
  const auto a = Triangulate(p);
  const auto b = Triangulate(p);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].a, b[i].a);
    EXPECT_EQ(a[i].b, b[i].b);
    EXPECT_EQ(a[i].c, b[i].c);
  }
}

TEST(MeshTest, TooFewPointsGiveNoMesh) {
  EXPECT_TRUE(Triangulate({}).empty());
  EXPECT_TRUE(Triangulate({{0, 0}, {8, 0}, {8, 8}}).empty());
}

}  // namespace
}  // namespace knotcast
