// The animation benchmarks (`knotcast bench --suite animation` and
// `--suite naive-pixels`): what learning from a few examples gets right,
// measured where the truth is known.
#ifndef KNOTCAST_DEMO_ANIMATION_SUITE_H_
#define KNOTCAST_DEMO_ANIMATION_SUITE_H_

#include <string>
#include <vector>

#include "json.h"
#include "knotcast/animation.h"
#include "knotcast/status.h"

namespace knotcast::demo {

// Multi-D in-betweening (§2.1.2, Fig. 3) on the synthetic wire-frame head:
// examples at the four corners and the centre of rotation 0-60 degrees x
// expression 0-1; errors at the unseen points of an 11 x 11 grid.
struct MultiDRow {
  std::string kernel, network;  // network: "rbf", "rbf-cv" (shape and lambda by leave-one-out), "hyperbf"
  double mean_error_px = 0, max_error_px = 0;
  double mean_error_pct = 0;  // of the head's height
};
std::vector<std::pair<double, double>> HeadExampleParams();  // (rotation degrees, expression), the five examples
Result<std::vector<MultiDRow>> RunMultiD();

// 1-D in-betweening (§2.1.1) on a real clip: knots tracked over it, every
// `every`-th frame kept as a key, the others in-betweened; within each run
// of frames whose knots the tracker kept (a reseed starts a new run).
struct InbetweenResult {
  std::string clip;
  size_t frames = 0, keys = 0, inbetweens = 0, knots = 0;
  double median_error_px = 0, p90_error_px = 0;  // in-betweened against tracked knots
  double ssim = 0, psnr = 0;            // rebuilt in-between frames against the source (FFmpeg, yuv420p)
  double ssim_hold = 0, psnr_hold = 0;  // the same frames shown as the last key (no in-betweening)
  double ssim_fade = 0;                 // cross-fade of the two keys without warping
};
Result<InbetweenResult> RunInbetween(const std::string& clip, int every, size_t max_frames, const std::string& work_dir,
                                     const KnotMapSettings& settings);

// Parallel deformation on synthetic data: a prototype that moves by a known
// smooth deformation, a target made from it by a known similarity and bump;
// the retargeted knots against the target's true ones, for both modes and
// for knots matched by hand (exact) and automatically (MatchFaceKnots).
// The retargeted motion's default smoothing (SmoothDisplacements): on
// Megamind's man driving its woman (half his size) 0 / 0.01 / 0.1 / 1 left
// 3.1 / 1.7 / 0 / 0 % of the triangles turned over, and 1 kept little more
// than the head's rigid motion.
constexpr double kRetargetSmoothing = 0.1;

struct RetargetRow {
  std::string correspondence, mode;
  double median_error_px = 0, p90_error_px = 0;
  double median_error_pct = 0;  // of the target face's width
};
constexpr int kRealGapFrames = 40;
struct RetargetAccuracy {
  double match_median_px = 0, match_p90_px = 0;       // automatic correspondence against the truth
  double match_similarity_median_px = 0;              // the same with the similarity alone (no flow)
  double face_width_px = 0;
  bool eyes = false;
  // The same face `real_gap_frames` later in the clip (at most
  // kRealGapFrames, within the shot), against the tracker's knots there.
  int real_gap_frames = 0;
  size_t real_knots = 0;
  double real_match_median_px = 0, real_match_p90_px = 0, real_similarity_median_px = 0;
  std::vector<RetargetRow> rows;
};
Result<RetargetAccuracy> RunRetargetAccuracy(const std::string& face_clip);

// The naive approach of Appendix 2 (Fig. 8): a wire-frame cube seen from
// `examples` directions spread over the sphere; pixels learned directly
// from the direction (Gaussian RBF, three widths, and a multiquadric),
// against knots learned with the same networks and drawn. Writes the strip
// picture (rows: truth, then each network on pixels, then on knots).
struct NaivePixelRow {
  std::string network, learned;  // learned: "pixels" or "knots"
  double rmse = 0;               // grey levels against the true drawing
  double brightness = 0;         // mean grey on the true lines over the truth's: < 1 is dark
  double ghost_share = 0;        // share of the picture's brightness more than 2 px from any true line
  double ssim = 0;               // OpenCV SSIM of the grey pictures, mean over the strip
};
Result<std::vector<NaivePixelRow>> RunNaivePixels(int examples, const std::string& picture_path);

JsonObject ToJson(const MultiDRow& r);
JsonObject ToJson(const InbetweenResult& r);
JsonObject ToJson(const RetargetAccuracy& r);
JsonObject ToJson(const NaivePixelRow& r);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_ANIMATION_SUITE_H_
