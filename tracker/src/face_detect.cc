#include "face_detect.h"

#include <algorithm>
#include <tuple>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace knotcast {

// The order detectMultiScale lists faces in is its threads', not the
// picture's: ties are broken by position.
cv::Rect PickLargestFace(const std::vector<cv::Rect>& faces) {
  return *std::max_element(faces.begin(), faces.end(), [](const cv::Rect& a, const cv::Rect& b) {
    return std::make_tuple(a.area(), -a.y, -a.x) < std::make_tuple(b.area(), -b.y, -b.x);
  });
}

std::optional<cv::Rect> LargestFace(cv::CascadeClassifier& cascade, const cv::Mat& grey, const FaceSearch& search) {
  const double scale = std::min(1.0, search.detect_width / grey.cols);
  cv::Mat small;
  cv::resize(grey, small, cv::Size(), scale, scale, cv::INTER_AREA);
  cv::equalizeHist(small, small);
  std::vector<cv::Rect> faces;
  const int min_side = std::max(24, small.cols / search.min_side_divisor);
  cascade.detectMultiScale(small, faces, search.scale_factor, 4, 0, cv::Size(min_side, min_side));
  if (faces.empty()) return std::nullopt;
  const cv::Rect f = PickLargestFace(faces);
  return cv::Rect(int(f.x / scale), int(f.y / scale), int(f.width / scale), int(f.height / scale));
}

}  // namespace knotcast
