// Where a prototype face's knots are on another face: the automatic
// correspondence that parallel deformation needs (the paper matched by hand).
//
// Both faces are found (Haar cascade), aligned by a similarity from their
// eyes (or from the face boxes when the eyes are not both found), and the
// remaining difference is followed by dense optical flow from the prototype
// to the aligned target.
#ifndef KNOTCAST_FACE_MATCH_H_
#define KNOTCAST_FACE_MATCH_H_

#include <string>
#include <vector>

#include "knotcast/image.h"
#include "knotcast/status.h"
#include "knotcast/tracker.h"

namespace knotcast {

struct FaceMatchConfig {
  std::string face_cascade;  // empty: Debian's opencv-data frontal-face cascade
  std::string eye_cascade;   // empty: the eye cascade beside it
  bool refine_by_flow = true;  // false: the similarity alone
};

struct FaceMatch {
  std::vector<Knot> knots;       // in the target, one per prototype knot, in order
  std::vector<uint8_t> in_face;  // 1 where the prototype knot lies on the (slightly enlarged) face
  FaceBox prototype_face, target_face;
  bool aligned_by_eyes = false;  // false: by the face boxes
  // The similarity target = s R(angle) prototype + t.
  double scale = 1, angle_rad = 0, tx = 0, ty = 0;
};

// Fails (kInvalidArgument) when a face is not found in either picture or the
// face cascade cannot be loaded (missing, or not a cascade); an eye cascade
// that cannot be loaded leaves the alignment to the face boxes.
Result<FaceMatch> MatchFaceKnots(const FrameView& prototype, const std::vector<Knot>& knots, const FrameView& target,
                                 const FaceMatchConfig& config = {});

}  // namespace knotcast

#endif  // KNOTCAST_FACE_MATCH_H_
