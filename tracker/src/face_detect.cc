#include "face_detect.h"

#include <algorithm>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace knotcast {

std::optional<cv::Rect> LargestFace(cv::CascadeClassifier& cascade, const cv::Mat& grey, const FaceSearch& search) {
  const double scale = std::min(1.0, search.detect_width / grey.cols);
  cv::Mat small;
  cv::resize(grey, small, cv::Size(), scale, scale, cv::INTER_AREA);
  cv::equalizeHist(small, small);
  std::vector<cv::Rect> faces;
  const int min_side = std::max(24, small.cols / search.min_side_divisor);
  cascade.detectMultiScale(small, faces, search.scale_factor, 4, 0, cv::Size(min_side, min_side));
  if (faces.empty()) return std::nullopt;
  const cv::Rect f =
      *std::max_element(faces.begin(), faces.end(), [](const cv::Rect& a, const cv::Rect& b) { return a.area() < b.area(); });
  return cv::Rect(int(f.x / scale), int(f.y / scale), int(f.width / scale), int(f.height / scale));
}

}  // namespace knotcast
