// Knot tracking in video: pyramidal Lucas-Kanade with a forward-backward
// check, seeded by good-features-to-track, denser on a detected face.
#ifndef KNOTCAST_TRACKER_H_
#define KNOTCAST_TRACKER_H_

#include <memory>
#include <string>

#include "knotcast/encoder.h"

namespace knotcast {

struct TrackerConfig {
  int max_knots = 48;             // knots seeded, 4..kMaxKnots (the codec adds the border knots)
  double face_share = 0.6;        // share of the knots placed on the face when one is found, 0..1
  std::string face_cascade;       // Haar cascade file; empty: Debian's opencv-data frontal-face cascade
  bool detect_face = true;        // false: spread the knots over the whole frame
  int pyramid_levels = 3;         // extra pyramid levels, 0..6
  int window = 21;                // Lucas-Kanade window, pixels, 5..63 (an even one is rounded up to odd)
  double max_fb_error = 1.0;      // forward-backward disagreement (pixels) above which a knot is lost, > 0
  double reseed_fraction = 0.5;   // replace the whole set when more than this share is lost at once, 0..1
  double quality_level = 0.01;    // goodFeaturesToTrack's corner quality, relative to the best corner, 1e-6..1
  bool anchor_to_seed = true;     // refine each knot against the frame it was seeded on (no drift)
  // Repair of lost knots, and of outliers: knots whose motion this frame
  // disagrees with the smooth motion field of the others.
  enum class Repair {
    kNeighbours,  // a lost knot moves with its nearest good neighbours; no outlier test
    kRbf,         // a smoothing thin-plate spline of the good knots' motion (lambda by
                  // closed-form leave-one-out) predicts lost knots, within the range
                  // of their nearest neighbours' motion; a knot whose leave-one-out
                  // residual is an outlier is repaired the same way
  };
  Repair repair = Repair::kRbf;
  // A knot is an outlier when its leave-one-out residual exceeds both this
  // (pixels, at 240 pixels of tracked width; scaled with it) and
  // outlier_spread times the residuals' robust spread (1.4826 x median).
  double outlier_min_px = 2.0;  // >= 0
  double outlier_spread = 4.0;  // > 0
};

struct FaceBox {
  int x = 0, y = 0, width = 0, height = 0;  // empty when no face was found
};

class Tracker : public KnotSource {
 public:
  // Fails (kInvalidArgument) on a setting outside its range above, or NaN.
  static Result<std::unique_ptr<Tracker>> Create(const TrackerConfig& config);
  ~Tracker() override = default;

  // The first call seeds. Lost knots are re-predicted from their neighbours'
  // motion and flagged in KnotSet::repaired; when too many are lost at once
  // the set is replaced and KnotSet::generation changes.
  Result<KnotSet> Track(const FrameView& frame) override = 0;
  Result<KnotSet> Reseed(const FrameView& frame) override = 0;
  // Pyramidal Lucas-Kanade from the view's picture to the frame, checked
  // forwards and backwards; lost knots are repaired from their neighbours.
  Result<KnotSet> Relocate(const FrameView& view, const std::vector<Knot>& knots, const FrameView& frame) override = 0;

  // The face found at the last seeding (empty if none).
  virtual FaceBox face() const = 0;
  // Why the face detector is not in use, or empty.
  virtual const std::string& warning() const = 0;
};

// The face cascade Debian's opencv-data package installs.
const char* DefaultFaceCascadePath();

}  // namespace knotcast

#endif  // KNOTCAST_TRACKER_H_
