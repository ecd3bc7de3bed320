// The largest face a Haar cascade finds, for the tracker's seeding and for
// matching a face between two pictures.
#ifndef KNOTCAST_TRACKER_FACE_DETECT_H_
#define KNOTCAST_TRACKER_FACE_DETECT_H_

#include <optional>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/objdetect.hpp>

namespace knotcast {

// Where and how finely to look: on the grey picture shrunk to at most
// `detect_width` pixels wide and histogram-equalised, at detectMultiScale's
// `scale_factor`, for faces at least max(24, that width / min_side_divisor)
// pixels across.
struct FaceSearch {
  double detect_width = 360;
  double scale_factor = 1.1;
  int min_side_divisor = 10;
};

// The largest of `faces` (not empty); of equal ones the highest, then the
// leftmost, whatever order they come in.
cv::Rect PickLargestFace(const std::vector<cv::Rect>& faces);

// In the grey picture's pixels; nothing when no face is found.
std::optional<cv::Rect> LargestFace(cv::CascadeClassifier& cascade, const cv::Mat& grey, const FaceSearch& search);

}  // namespace knotcast

#endif  // KNOTCAST_TRACKER_FACE_DETECT_H_
