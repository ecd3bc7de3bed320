// An avatar driven by a call: the receiver shows another face (or any
// face picture) moved by the sender's knots, by parallel deformation, and
// nothing of the sender's own picture.
#ifndef KNOTCAST_DEMO_AVATAR_H_
#define KNOTCAST_DEMO_AVATAR_H_

#include <cstdint>
#include <string>
#include <vector>

#include "knotcast/animation.h"
#include "knotcast/decoder.h"
#include "knotcast/status.h"

namespace knotcast::demo {

class AvatarDriver {
 public:
  // `avatar`: a picture with a face the face detector finds.
  static Result<AvatarDriver> Create(const Image& avatar, DeformationMode mode, double smoothing);

  // The avatar moved as the decoder's knots move now. Whenever the decoder's
  // knots are new (a keyframe), the correspondence is found again from the
  // view it shows to the avatar; until one is found (no face in the view,
  // nothing received yet) the avatar is shown as it is.
  const Image& Drive(const Decoder& decoder);

  int width() const { return avatar_.image.width; }
  int height() const { return avatar_.image.height; }
  uint64_t frames_driven() const { return driven_; }  // frames the knots moved the avatar
  uint64_t frames_still() const { return still_; }    // frames it was shown as it is
  uint64_t matches() const { return matches_; }       // correspondences found
  const std::string& last_problem() const { return problem_; }

 private:
  KnotView avatar_;  // the picture; knots are set per correspondence
  DeformationMode mode_ = DeformationMode::kScaleModulated;
  double smoothing_ = 0;
  bool have_family_ = false, ready_ = false;
  uint32_t family_ = 0;
  std::vector<size_t> used_;
  ParallelDeformation deformation_;
  Image shown_;
  uint64_t driven_ = 0, still_ = 0, matches_ = 0;
  std::string problem_;
};

Result<Image> LoadPicture(const std::string& path);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_AVATAR_H_
