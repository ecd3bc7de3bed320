#include "mesh.h"

#include <algorithm>
#include <utility>

namespace knotcast {
namespace {

using Wide = __int128;

// > 0 when d lies strictly inside the circumcircle of the positively
// oriented triangle (a, b, c). Exact for |coordinates| <= 2^20.
int InCircle(IntPoint a, IntPoint b, IntPoint c, IntPoint d) {
  const int64_t adx = a.x - d.x, ady = a.y - d.y;
  const int64_t bdx = b.x - d.x, bdy = b.y - d.y;
  const int64_t cdx = c.x - d.x, cdy = c.y - d.y;
  const Wide alift = Wide(adx) * adx + Wide(ady) * ady;
  const Wide blift = Wide(bdx) * bdx + Wide(bdy) * bdy;
  const Wide clift = Wide(cdx) * cdx + Wide(cdy) * cdy;
  const Wide det = alift * (Wide(bdx) * cdy - Wide(cdx) * bdy) -
                   blift * (Wide(adx) * cdy - Wide(cdx) * ady) +
                   clift * (Wide(adx) * bdy - Wide(bdx) * ady);
  // The sign convention holds whatever the axis directions, as long as the
  // triangle's Orient() is positive in the same coordinates.
  return det > 0 ? 1 : (det < 0 ? -1 : 0);
}

}  // namespace

int64_t Orient(IntPoint a, IntPoint b, IntPoint c) {
  return int64_t(b.x - a.x) * (c.y - a.y) - int64_t(b.y - a.y) * (c.x - a.x);
}

std::vector<Triangle> Triangulate(const std::vector<IntPoint>& p) {
  std::vector<Triangle> tris;
  if (p.size() < 4 || p.size() > 65535) return tris;
  auto make = [&](uint16_t a, uint16_t b, uint16_t c) {
    if (Orient(p[a], p[b], p[c]) < 0) std::swap(b, c);
    return Triangle{a, b, c};
  };
  tris.push_back(make(0, 1, 2));
  tris.push_back(make(0, 2, 3));

  std::vector<std::pair<uint16_t, uint16_t>> edges;
  std::vector<Triangle> kept;
  for (size_t i = 4; i < p.size(); ++i) {
    const IntPoint q = p[i];
    edges.clear();
    kept.clear();
    for (const Triangle& t : tris) {
      if (InCircle(p[t.a], p[t.b], p[t.c], q) > 0) {
        edges.emplace_back(t.a, t.b);
        edges.emplace_back(t.b, t.c);
        edges.emplace_back(t.c, t.a);
      } else {
        kept.push_back(t);
      }
    }
    if (edges.empty()) continue;  // duplicate of an existing point
    // The cavity's boundary: edges not shared (in opposite direction) by two bad triangles.
    std::vector<Triangle> added;
    for (size_t e = 0; e < edges.size(); ++e) {
      bool shared = false;
      for (size_t f = 0; f < edges.size() && !shared; ++f)
        shared = f != e && edges[f].first == edges[e].second && edges[f].second == edges[e].first;
      if (shared) continue;
      const IntPoint u = p[edges[e].first], v = p[edges[e].second];
      const int64_t o = Orient(u, v, q);
      if (o == 0) continue;  // q lies on this hull edge: it splits it
      if (o < 0) {           // cannot happen with exact predicates; keep the old mesh
        added.clear();
        kept = tris;
        break;
      }
      added.push_back(Triangle{edges[e].first, edges[e].second, static_cast<uint16_t>(i)});
    }
    kept.insert(kept.end(), added.begin(), added.end());
    tris.swap(kept);
  }
  return tris;
}

}  // namespace knotcast
