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
// Whether a triangle the knots turned over (its corners in the other order
// than in the view) is measured. A receiver draws such triangles first
// (ReceiverState::DepthOrder), under the triangles folded over them: with
// the border knots fixed, every pixel a turned triangle covers is also
// covered by one that is not, so kHidden still measures every pixel drawn.
enum class TurnedTriangles { kCounted, kHidden };
// With `give_up_above`, the measurement may stop as soon as the sum passes
// it (a candidate that cannot win): the sum returned is then above it, and
// neither it nor the samples are the whole triangles'.
WarpError MeasureWarpError(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                           const std::vector<Triangle>& tris, const FrameView& target, int grid,
                           uint64_t give_up_above = UINT64_MAX, TurnedTriangles turned = TurnedTriangles::kCounted);
// The same over `count` triangles from `tris`: the sum over a mesh is the sum
// of its triangles' (the knot search measures them one at a time).
WarpError MeasureWarpError(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                           const Triangle* tris, size_t count, const FrameView& target, int grid,
                           uint64_t give_up_above = UINT64_MAX, TurnedTriangles turned = TurnedTriangles::kCounted);

// MeasureWarpError for the knot search, which measures the same triangle
// at the same corners again and again: when a knot is visited again after a
// neighbour moved (its other triangles are as they were) and when it starts
// from its own place (its neighbours measured that). Each triangle of a mesh
// keeps its last few whole measurements by where its corners were.
class MeshErrorMemo {
 public:
  // Forgets everything: a new target, or a mesh of `triangles` triangles.
  void Reset(size_t triangles);
  // MeasureWarpError over the triangles `ids` of `mesh` (the mesh Reset
  // was told of), with the same give_up_above: the whole sum when it is at
  // most that, else some sum above it. `turned` must be the same for every
  // call between two Resets (what is remembered was measured with it).
  WarpError Measure(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                    const std::vector<Triangle>& mesh, const std::vector<uint32_t>& ids, const FrameView& target,
                    int grid, uint64_t give_up_above = UINT64_MAX, TurnedTriangles turned = TurnedTriangles::kCounted);

 private:
  static constexpr int kEntries = 16;
  struct Entry {
    Knot a, b, c;  // the corners' places
    WarpError error;
  };
  struct Slot {
    uint32_t key[kEntries];  // hashes of the entries' corners, scanned first (one cache line)
    Entry entry[kEntries];
    int count = 0, next = 0;  // entries held; the one replaced next
  };
  std::vector<Slot> slots_;
};

// The same picture computed the obvious way: for every pixel, the last
// triangle that contains it, its affine map in double precision and a
// double-precision bilinear sample. For tests only: O(pixels x triangles).
void WarpMeshReference(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                       const std::vector<Triangle>& tris, Image* dst);

// The samplers under both warps, exposed for their tests: n bilinear
// samples of `src` at (sx, sy) + i (gsx, gsy) (32.32 fixed point) into
// `out` (3n bytes). The portable one clamps positions into the picture when
// asked; the SIMD one needs positions inside it and returns false (writing
// nothing) when this CPU (SSE4.1) or span cannot take it. Both give the
// same bytes.
void SampleSpanPortable(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy, bool clamp,
                        uint8_t* out);
bool SampleSpanSimd(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy, uint8_t* out);
// What MeasureWarpError adds up for a span: the sum of |sample - target|
// over the n samples and three channels, the target's pixels target_step
// bytes apart. The SIMD one samples and compares in one go (the knot
// search's inner loop), under the same conditions as SampleSpanSimd.
uint64_t SpanErrorPortable(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy,
                           const uint8_t* target, int target_step);
bool SpanErrorSimd(const Image& src, int n, int64_t sx, int64_t sy, int64_t gsx, int64_t gsy, const uint8_t* target,
                   int target_step, uint64_t* sum);

// ---------------------------------------------------------------------------
// Thin-plate-spline warp: the smooth map (r^2 log r plus an affine part) that
// takes every destination knot to its place in the view, with no seams where
// the mesh has triangle edges.

// The backward map on a lattice: source position of every pixel (x, y) with
// x, y multiples of `step` (plus the last row and column); bilinear between.
struct TpsField {
  int width = 0, height = 0, step = 0;
  std::vector<int> xs, ys;       // lattice columns and rows, pixels
  std::vector<float> sx, sy;     // ys.size() x xs.size(), source position in pixels
  bool identity = false;         // every knot is where the view has it: the picture is the view
};

// Pixels between lattice lines for `knots` knots on a width x height
// picture: the largest power of two, 4..16, within a fifth of the knots'
// mean spacing. The field bends on the scale of that spacing, so the
// interpolation error stays far below a pixel at any size (the tests
// measure it) with 1/16..1/256 of the kernel evaluations of an exact field.
int TpsLatticeStep(int width, int height, size_t knots);

// The spline's regularisation lambda (inputs scaled to unit RMS radius): a
// smoothing spline, since tracked and quantised knots carry noise that an
// interpolating one would bend the picture around. Part of the bitstream's
// definition of the warp: encoder and decoder must agree. 0.01 beat 0, 1e-3
// and 0.1 on every development clip (SSIM at 8 kbit/s).
constexpr double kTpsSmoothing = 0.01;

// Fits the spline to the knots (they must be as many on both sides, at
// least 3 and not all on one line; affine motion is reproduced exactly) and evaluates it on the lattice. False
// when there is no such spline; `field` is then untouched.
bool ComputeTpsField(const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, int width, int height,
                     int step, TpsField* field);

// Renders `dst` (sized like `src`) through the field, on the pixels whose x
// and y are multiples of `grid` (all of them for grid 1), with the mesh
// warp's sampler.
void WarpTpsField(const Image& src, const TpsField& field, Image* dst, int grid = 1);

// ComputeTpsField + WarpTpsField; false (dst untouched) when there is no spline.
bool WarpTps(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots, Image* dst,
             int grid = 1);

// The same picture the obvious way, for tests: the spline evaluated exactly
// in double precision at every pixel and a double-precision bilinear sample.
bool WarpTpsReference(const Image& src, const std::vector<Knot>& src_knots, const std::vector<Knot>& dst_knots,
                      Image* dst);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_WARP_H_
