// Animation from examples (the paper's §2): knots learned as a function of
// time or of a parameter vector from a few examples, pictures made by
// warping the example views to the knots, and parallel deformation, which
// moves another object's knots with a prototype's motion.
//
// Everything here works on knots, not pixels: knot positions are smooth in
// the parameters, pixels are not (the paper's Appendix 2).
#ifndef KNOTCAST_ANIMATION_H_
#define KNOTCAST_ANIMATION_H_

#include <cstddef>
#include <memory>
#include <vector>

#include "knotcast/image.h"
#include "knotcast/rbf.h"
#include "knotcast/status.h"

namespace knotcast {

// Hard limits on what the animation calls take.
constexpr size_t kMaxAnimationExamples = 4096;
constexpr size_t kMaxAnimationKnots = 1024;  // 2 outputs per knot, within kMaxRbfOutputs
constexpr int kMaxAnimationParams = 16;

// ---------------------------------------------------------------------------
// Knots as a function of parameters.

enum class KnotNetwork {
  kRbf,      // a centre on every example, exact interpolation (RbfModel)
  kHyperBf,  // fewer centres than examples, moved, with a learned diagonal metric (HyperBfModel)
};

struct KnotMapSettings {
  KnotNetwork network = KnotNetwork::kRbf;
  // kPolyharmonic3 with a linear term is the natural cubic spline in 1-D
  // and smooth in any dimension, with no shape to choose.
  RbfKernel kernel = RbfKernel::kPolyharmonic3;
  double shape = 1.0;  // e, in inputs scaled to unit RMS radius; kernels with a shape only
  // kRbf: pick the shape (kernels with one) and lambda by closed-form
  // leave-one-out cross-validation instead of using `shape` and lambda 0.
  // Needs more examples than polynomial terms.
  bool cross_validate = false;
  RbfPolynomial polynomial = RbfPolynomial::kLinear;
  int hyperbf_centres = 0;       // kHyperBf: 0 means one fewer than the examples (at least 1)
  int hyperbf_iterations = 400;  // kHyperBf: steepest-descent iterations
  // Scale each parameter by its spread over the examples first, so that
  // degrees and a 0..1 expression weigh alike (the networks' own scaling is
  // one factor for all dimensions). HyperBF learns its metric on top.
  bool normalise_params = true;
};

// N examples: their parameters (N x dims) and knots (N sets of the same count).
struct KnotExamples {
  int dims = 0;
  std::vector<double> params;
  std::vector<std::vector<Knot>> knots;
  size_t count() const { return knots.size(); }
  Status Check() const;  // sizes agree and are within the limits above, values finite
};

class KnotMap {
 public:
  static Result<KnotMap> Learn(const KnotExamples& examples, const KnotMapSettings& settings);

  int dims() const { return dims_; }
  size_t knot_count() const { return knots_; }
  // The knots at `params` (dims() values).
  std::vector<Knot> Evaluate(const double* params) const;
  std::vector<Knot> Evaluate(const std::vector<double>& params) const { return Evaluate(params.data()); }

 private:
  int dims_ = 0;
  size_t knots_ = 0;
  std::vector<double> param_offset_, param_scale_;
  std::shared_ptr<const RbfModel> rbf_;
  std::shared_ptr<const HyperBfModel> hyperbf_;
};

// ---------------------------------------------------------------------------
// Pictures from knots.

// A picture with its knots: a key frame, an example, a target.
struct KnotView {
  Image image;
  std::vector<Knot> knots;
};

enum class WarpMethod {
  kMesh,             // piecewise affine on the Delaunay triangulation of the view's knots
  kThinPlateSpline,  // one smooth map, no seams
};

// The view's picture with its knots moved to `knots` (as many as the view
// has). The picture's corners and edge midpoints are held fixed, so the
// background stays where it is and every pixel is covered.
Result<Image> WarpView(const KnotView& view, const std::vector<Knot>& knots, WarpMethod method);

// The share of the view's mesh triangles (rim included) that `knots` turn
// over: where the warp folds the picture onto itself. 0 for a clean warp.
double FoldedTriangleShare(const KnotView& view, const std::vector<Knot>& knots);

// Several views (same picture size, same knot count) each warped to `knots`
// and blended pixel by pixel with `weights` (>= 0, not all 0; normalised).
// Fails (kInvalidArgument) on a null or malformed view, also one of weight 0.
Result<Image> BlendViews(const std::vector<const KnotView*>& views, const std::vector<double>& weights,
                         const std::vector<Knot>& knots, WarpMethod method);

// ---------------------------------------------------------------------------
// 1-D in-betweening (§2.1.1): key frames at times, the frames between them.

struct InbetweenKey {
  double time = 0;  // seconds, or any unit; keys need distinct times
  KnotView view;
};

class Inbetweener {
 public:
  // At least two keys, one picture size and knot count among them.
  static Result<Inbetweener> Create(std::vector<InbetweenKey> keys, const KnotMapSettings& settings,
                                    WarpMethod method);

  double first_time() const { return keys_.front().time; }
  double last_time() const { return keys_.back().time; }
  const std::vector<InbetweenKey>& keys() const { return keys_; }

  // Knots by the RBF in time; at a key's time, that key's knots.
  std::vector<Knot> KnotsAt(double time) const;
  // The picture: the two keys around `time` (the nearest one outside the
  // keys' span) warped to KnotsAt(time), cross-faded linearly in time.
  Result<Image> FrameAt(double time) const;

 private:
  Inbetweener() = default;  // only Create makes one: there is nothing to in-between without keys
  std::vector<InbetweenKey> keys_;  // sorted by time
  KnotMap map_;
  WarpMethod method_ = WarpMethod::kMesh;
};

// ---------------------------------------------------------------------------
// Parallel deformation (§2.3, eq. 5).

enum class DeformationMode {
  // O'_B(t) = R'_B + [O_B(t) - R_B], then displaced by the prototype's
  // barycentre motion: the target's knots move exactly as the prototype's.
  kParallel,
  // Footnote 2: the difference vector modulated by size. With rho the
  // target's size over the prototype's (RMS radius about the barycentre) and
  // sigma(t) the prototype's size now over its size at the reference,
  //   O'_B(t) = sigma(t) R'_B + rho [O_B(t) - sigma(t) R_B],
  // displaced by rho times the prototype's barycentre motion: a prototype
  // that comes closer makes the target grow without taking the prototype's
  // shape, and a smaller target moves by proportionally less.
  kScaleModulated,
};

class ParallelDeformation {
 public:
  // The two reference configurations, knot for knot (at least 2, not all in
  // one place).
  static Result<ParallelDeformation> Create(const std::vector<Knot>& prototype_reference,
                                            const std::vector<Knot>& target_reference, DeformationMode mode);

  // The target's knots for the prototype's knots `prototype_now`.
  Result<std::vector<Knot>> Apply(const std::vector<Knot>& prototype_now) const;

  double size_ratio() const { return rho_; }  // target over prototype

 private:
  DeformationMode mode_ = DeformationMode::kParallel;
  std::vector<Knot> proto_, target_;  // the references, barycentric
  Knot proto_centre_, target_centre_;
  double proto_radius_ = 1, rho_ = 1;
};

// `moved` with its displacements from `reference` smoothed by a thin-plate
// spline over the reference positions (regularisation `lambda`, inputs at
// unit RMS radius; 0 returns `moved`): tracking noise that would turn
// small triangles over is taken out, the motion of the whole is kept.
Result<std::vector<Knot>> SmoothDisplacements(const std::vector<Knot>& reference, const std::vector<Knot>& moved,
                                              double lambda);

// Knots relative to their barycentre, and the barycentre.
std::vector<Knot> BarycentricKnots(const std::vector<Knot>& knots, Knot* barycentre);

}  // namespace knotcast

#endif  // KNOTCAST_ANIMATION_H_
