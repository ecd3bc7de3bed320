#include "knotcast/face_match.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <optional>

#include <opencv2/imgproc.hpp>
#include <opencv2/objdetect.hpp>
#include <opencv2/video/tracking.hpp>

#include "face_detect.h"

namespace knotcast {
namespace {

cv::Mat Grey(const FrameView& f) {
  const cv::Mat bgr(f.height, f.width, CV_8UC3, const_cast<uint8_t*>(f.data), size_t(f.stride));
  cv::Mat g;
  cv::cvtColor(bgr, g, cv::COLOR_BGR2GRAY);
  return g;
}

// The centres of the largest eye found in each half of the face's upper part.
std::optional<std::pair<cv::Point2d, cv::Point2d>> Eyes(cv::CascadeClassifier& cascade, const cv::Mat& grey,
                                                         const cv::Rect& face) {
  const cv::Rect upper = cv::Rect(face.x, face.y + face.height / 8, face.width, face.height / 2) &
                         cv::Rect(0, 0, grey.cols, grey.rows);
  if (upper.area() <= 0) return std::nullopt;
  cv::Mat roi;
  cv::equalizeHist(grey(upper), roi);
  std::vector<cv::Rect> eyes;
  const int min_side = std::max(8, face.width / 10);
  cascade.detectMultiScale(roi, eyes, 1.1, 3, 0, cv::Size(min_side, min_side), cv::Size(face.width / 2, face.width / 2));
  std::optional<cv::Rect> left, right;
  for (const cv::Rect& e : eyes) {
    auto& side = (e.x + e.width / 2 < upper.width / 2) ? left : right;
    if (!side || side->area() < e.area()) side = e;
  }
  if (!left || !right) return std::nullopt;
  auto centre = [&](const cv::Rect& e) {
    return cv::Point2d(upper.x + e.x + e.width * 0.5, upper.y + e.y + e.height * 0.5);
  };
  return std::make_pair(centre(*left), centre(*right));
}

FaceBox BoxOf(const cv::Rect& r) { return FaceBox{r.x, r.y, r.width, r.height}; }

// False when the file is missing or is not a cascade: OpenCV throws on a
// file that does not parse (a text file), which must not leave the library.
bool LoadCascade(const std::string& path, cv::CascadeClassifier* cascade) {
  if (!std::ifstream(path).good()) return false;
  try {
    return cascade->load(path);
  } catch (const cv::Exception&) {
    return false;
  }
}

}  // namespace

Result<FaceMatch> MatchFaceKnots(const FrameView& prototype, const std::vector<Knot>& knots, const FrameView& target,
                                 const FaceMatchConfig& config) {
  for (const FrameView* f : {&prototype, &target})
    if (!f->data || f->width < 16 || f->height < 16 || f->stride < std::ptrdiff_t(f->width) * 3)
      return InvalidArgument("face match: picture too small or malformed");
  const std::string face_path = config.face_cascade.empty() ? DefaultFaceCascadePath() : config.face_cascade;
  std::string eye_path = config.eye_cascade;
  if (eye_path.empty()) {
    eye_path = face_path.substr(0, face_path.find_last_of('/') + 1) + "haarcascade_eye.xml";
  }
  cv::CascadeClassifier face_cascade, eye_cascade;
  if (!LoadCascade(face_path, &face_cascade))
    return InvalidArgument("face match: cannot load the face cascade " + face_path + " (install opencv-data)");
  const bool have_eyes = LoadCascade(eye_path, &eye_cascade);

  const cv::Mat pg = Grey(prototype), tg = Grey(target);
  const auto pf = LargestFace(face_cascade, pg, FaceSearch{});
  if (!pf) return InvalidArgument("face match: no face found in the prototype");
  const auto tf = LargestFace(face_cascade, tg, FaceSearch{});
  if (!tf) return InvalidArgument("face match: no face found in the target");

  FaceMatch m;
  m.prototype_face = BoxOf(*pf);
  m.target_face = BoxOf(*tf);
  std::optional<std::pair<cv::Point2d, cv::Point2d>> pe, te;
  if (have_eyes) pe = Eyes(eye_cascade, pg, *pf), te = Eyes(eye_cascade, tg, *tf);
  if (pe && te) {
    const cv::Point2d dp = pe->second - pe->first, dt = te->second - te->first;
    m.scale = std::hypot(dt.x, dt.y) / std::max(1e-6, std::hypot(dp.x, dp.y));
    m.angle_rad = std::atan2(dt.y, dt.x) - std::atan2(dp.y, dp.x);
    // Eyes that disagree with the face boxes by far were found wrongly.
    const double box_scale = double(tf->width) / pf->width;
    m.aligned_by_eyes = m.scale > 0.7 * box_scale && m.scale < 1.4 * box_scale && std::abs(m.angle_rad) < 0.5;
    if (m.aligned_by_eyes) {
      const double c = m.scale * std::cos(m.angle_rad), s = m.scale * std::sin(m.angle_rad);
      m.tx = te->first.x - (c * pe->first.x - s * pe->first.y);
      m.ty = te->first.y - (s * pe->first.x + c * pe->first.y);
    }
  }
  if (!m.aligned_by_eyes) {
    m.scale = double(tf->width) / pf->width;
    m.angle_rad = 0;
    m.tx = (tf->x + tf->width * 0.5) - m.scale * (pf->x + pf->width * 0.5);
    m.ty = (tf->y + tf->height * 0.5) - m.scale * (pf->y + pf->height * 0.5);
  }
  const double c = m.scale * std::cos(m.angle_rad), s = m.scale * std::sin(m.angle_rad);
  auto to_target = [&](double x, double y) { return Knot{float(c * x - s * y + m.tx), float(s * x + c * y + m.ty)}; };

  cv::Mat flow;
  if (config.refine_by_flow) {
    // The target brought onto the prototype's frame: aligned(x) = target(S x).
    const cv::Matx23d S(c, -s, m.tx, s, c, m.ty);
    cv::Mat aligned;
    cv::warpAffine(tg, aligned, S, pg.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP, cv::BORDER_REPLICATE);
    // Different people differ in brightness and contrast: compare them equalised.
    cv::Mat a, b;
    cv::equalizeHist(pg, a);
    cv::equalizeHist(aligned, b);
    cv::Ptr<cv::DISOpticalFlow> dis = cv::DISOpticalFlow::create(cv::DISOpticalFlow::PRESET_MEDIUM);
    dis->calc(a, b, flow);
  }
  // Flow further than this is a mismatch, not a correspondence.
  const double max_flow = 0.12 * pf->width;
  const cv::Rect2d face_zone(pf->x - 0.15 * pf->width, pf->y - 0.2 * pf->height, pf->width * 1.3, pf->height * 1.4);
  for (const Knot& k : knots) {
    double x = k.x, y = k.y;
    if (!flow.empty()) {
      const int xi = std::clamp(int(std::lround(x)), 0, flow.cols - 1), yi = std::clamp(int(std::lround(y)), 0, flow.rows - 1);
      cv::Vec2f f(0, 0);
      // Median of a 5x5 neighbourhood: one pixel's flow is noisy on a face.
      std::vector<float> fx, fy;
      for (int dy = -2; dy <= 2; ++dy)
        for (int dx = -2; dx <= 2; ++dx) {
          const cv::Vec2f v = flow.at<cv::Vec2f>(std::clamp(yi + dy, 0, flow.rows - 1), std::clamp(xi + dx, 0, flow.cols - 1));
          fx.push_back(v[0]), fy.push_back(v[1]);
        }
      std::nth_element(fx.begin(), fx.begin() + 12, fx.end());
      std::nth_element(fy.begin(), fy.begin() + 12, fy.end());
      f = {fx[12], fy[12]};
      if (std::hypot(f[0], f[1]) <= max_flow) x += f[0], y += f[1];
    }
    m.knots.push_back(to_target(x, y));
    m.in_face.push_back(face_zone.contains(cv::Point2d(k.x, k.y)) ? 1 : 0);
  }
  return m;
}

}  // namespace knotcast
