// The mesh of a characteristic view: an exact-arithmetic Delaunay
// triangulation of its quantised knots, so the encoder and every decoder build
// the same triangles from the same integers and the mesh is never sent.
#ifndef KNOTCAST_CODEC_MESH_H_
#define KNOTCAST_CODEC_MESH_H_

#include <cstdint>
#include <vector>

namespace knotcast {

struct IntPoint {
  int32_t x = 0;
  int32_t y = 0;
};
inline bool operator==(const IntPoint& a, const IntPoint& b) { return a.x == b.x && a.y == b.y; }
inline bool operator!=(const IntPoint& a, const IntPoint& b) { return !(a == b); }

struct Triangle {
  uint16_t a = 0, b = 0, c = 0;  // knot indices, counter-clockwise on screen (positive orient())
};

// Twice the signed area of (a, b, c) in image coordinates (y down).
int64_t Orient(IntPoint a, IntPoint b, IntPoint c);

// Delaunay triangulation of `points`, whose first four entries must be the
// corners of the axis-aligned hull that contains all of them: (0,0), (W,0),
// (W,H), (0,H). Points are inserted in order (Bowyer-Watson); a point that
// duplicates an earlier one is left out of the mesh. |coordinates| <= 2^20.
std::vector<Triangle> Triangulate(const std::vector<IntPoint>& points);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_MESH_H_
