// Piecewise-affine backward warp of a characteristic view (the paper's §2.2
// texture mapping with triangular elements).
#ifndef KNOTCAST_CODEC_WARP_H_
#define KNOTCAST_CODEC_WARP_H_

#include <cstdint>
#include <vector>

#include "knotcast/image.h"
#include "mesh.h"

namespace knotcast {

// Renders `dst` (already sized like `src`) so that every triangle of `tris`,
// with vertices at `dst_knots`, shows the view `src` through that triangle's
// affine map to `src_knots`. Each destination triangle is rasterised once with
// a top-left fill rule, so pixels on shared edges are drawn exactly once; where
// the mesh folds, later triangles are drawn over earlier ones. Pixels covered
// by no triangle keep what `dst` held.
//
// With `grid` > 1 only pixels whose x and y are multiples of `grid` are drawn,
// each with exactly the value the full render gives it: the encoder measures
// its error on such a grid at a fraction of the cost.
void WarpMesh(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
              const std::vector<Triangle>& tris, Image* dst, int grid = 1);

// The absolute difference between the warped triangles and `target`, summed
// over their pixels on the grid: what the encoder weighs a knot's move by.
struct WarpError {
  uint64_t sum = 0;      // grey levels, all channels
  uint64_t samples = 0;  // pixel channels visited
  double mean() const { return samples ? double(sum) / samples : 0.0; }
};
WarpError MeasureWarpError(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                           const std::vector<Triangle>& tris, const FrameView& target, int grid);

// The same picture computed the obvious way: for every pixel, the last
// triangle that contains it, its affine map in double precision and a
// double-precision bilinear sample. For tests only: O(pixels x triangles).
void WarpMeshReference(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                       const std::vector<Triangle>& tris, Image* dst);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_WARP_H_
