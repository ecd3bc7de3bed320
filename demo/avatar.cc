#include "avatar.h"

#include <filesystem>

#include <opencv2/imgcodecs.hpp>

#include "knotcast/face_match.h"
#include "video_io.h"

namespace knotcast::demo {

Result<Image> LoadPicture(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) return IoError("cannot read image " + path);
  const cv::Mat m = cv::imread(path, cv::IMREAD_COLOR);
  if (m.empty()) return InvalidArgument(path + " is not an image OpenCV reads");
  if (m.cols < 16 || m.rows < 16 || m.cols > 8192 || m.rows > 8192)
    return InvalidArgument(path + ": image size out of range (16..8192)");
  return FromMat(m);
}

Result<AvatarDriver> AvatarDriver::Create(const Image& avatar, DeformationMode mode, double smoothing) {
  if (avatar.width < 16 || avatar.height < 16 || avatar.pixels.size() != size_t(avatar.width) * avatar.height * 3)
    return InvalidArgument("avatar: picture too small or malformed");
  if (!(smoothing >= 0) || !std::isfinite(smoothing)) return InvalidArgument("avatar: smoothing must be >= 0");
  AvatarDriver d;
  d.avatar_.image = avatar;
  d.mode_ = mode;
  d.smoothing_ = smoothing;
  d.shown_ = avatar;
  return d;
}

const Image& AvatarDriver::Drive(const Decoder& decoder) {
  const DecodedKnots k = decoder.knots();
  if (k.now.empty()) {
    ++still_;
    return avatar_.image;
  }
  if (!have_family_ || k.family != family_) {
    have_family_ = true, family_ = k.family, ready_ = false;
    const Image& view = decoder.view_picture();
    auto match = MatchFaceKnots(view.view(), k.in_view, avatar_.image.view());
    if (match.ok()) {
      used_.clear();
      std::vector<Knot> proto, target;
      for (size_t i = 0; i < match->knots.size(); ++i)
        if (match->in_face[i]) used_.push_back(i), proto.push_back(k.in_view[i]), target.push_back(match->knots[i]);
      auto d = ParallelDeformation::Create(proto, target, mode_);
      if (d.ok() && used_.size() >= 3) {
        deformation_ = std::move(d).value();
        avatar_.knots = std::move(target);
        ready_ = true;
        ++matches_;
      } else {
        problem_ = d.ok() ? "too few knots on the face" : d.status().message();
      }
    } else {
      problem_ = match.status().message();
    }
  }
  if (!ready_) {
    ++still_;
    return avatar_.image;
  }
  std::vector<Knot> now;
  for (size_t i : used_) now.push_back(k.now[i]);
  auto deformed = deformation_.Apply(now);
  auto moved = deformed.ok() ? SmoothDisplacements(avatar_.knots, *deformed, smoothing_) : deformed;
  auto picture = moved.ok() ? WarpView(avatar_, *moved, WarpMethod::kMesh) : Result<Image>(moved.status());
  if (!picture.ok()) {
    problem_ = picture.status().message();
    ++still_;
    return avatar_.image;
  }
  shown_ = std::move(picture).value();
  ++driven_;
  return shown_;
}

}  // namespace knotcast::demo
