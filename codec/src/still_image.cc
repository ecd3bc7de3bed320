#include "still_image.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <opencv2/imgcodecs.hpp>

namespace knotcast {

Result<std::vector<uint8_t>> EncodeStill(const Image& image, int quality) {
  if (image.empty()) return InvalidArgument("empty picture");
  const cv::Mat mat(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.pixels.data()));
  std::vector<uint8_t> out;
  try {
    if (!cv::imencode(".webp", mat, out, {cv::IMWRITE_WEBP_QUALITY, std::clamp(quality, 1, 100)}))
      return Status(StatusCode::kInternal, "WebP encoder failed");
  } catch (const cv::Exception& e) {
    return Status(StatusCode::kInternal, std::string("WebP encoder failed: ") + e.what());
  }
  return out;
}

Result<std::vector<uint8_t>> EncodeStillToSize(const Image& image, size_t max_bytes, int* quality) {
  // Size grows about exponentially with quality: search on log(size) by
  // secant steps from the caller's guess, keeping the best fit found, at most
  // kProbes encodes (a keyframe search is most of an encoder's time otherwise).
  constexpr int kProbes = 5;
  int lo_q = 0, hi_q = 101;                // fits at lo_q, does not fit at hi_q
  double lo_log = 0, hi_log = 0;
  std::vector<uint8_t> best;
  int q = std::clamp(quality && *quality > 0 ? *quality : 50, 1, 100);
  const double target_log = std::log(double(std::max<size_t>(max_bytes, 1)));
  for (int probe = 0; probe < kProbes && hi_q - lo_q > 1; ++probe) {
    auto r = EncodeStill(image, q);
    if (!r.ok()) return r.status();
    const double l = std::log(double(std::max<size_t>(r->size(), 1)));
    if (r->size() <= max_bytes) {
      lo_q = q, lo_log = l, best = std::move(r.value());
    } else {
      hi_q = q, hi_log = l;
    }
    if (hi_q - lo_q <= 1) break;
    int next;
    if (lo_q > 0 && hi_q <= 100) {
      next = lo_q + static_cast<int>(std::lround((target_log - lo_log) / (hi_log - lo_log + 1e-9) * (hi_q - lo_q)));
    } else if (lo_q == 0) {
      next = q - std::max(4, q / 2);  // too big: come down fast
    } else {
      next = q + std::max(4, (100 - q) / 3);
    }
    q = std::clamp(next, lo_q + 1, hi_q - 1);
  }
  if (lo_q == 0) {
    auto r = EncodeStill(image, 1);
    if (!r.ok()) return r.status();
    best = std::move(r.value());
    lo_q = 1;
  }
  if (quality) *quality = lo_q;
  return best;
}

Result<Image> DecodeStill(const std::vector<uint8_t>& data, uint32_t codec, int width, int height) {
  if (codec != static_cast<uint32_t>(StillCodec::kWebP)) return Unsupported("unknown still-image codec");
  if (data.empty()) return Corrupt("keyframe without picture data");
  cv::Mat mat;
  try {
    mat = cv::imdecode(data, cv::IMREAD_COLOR);
  } catch (const cv::Exception&) {
    return Corrupt("keyframe picture does not decode");
  }
  if (mat.empty()) return Corrupt("keyframe picture does not decode");
  if (mat.cols != width || mat.rows != height || mat.type() != CV_8UC3)
    return Corrupt("keyframe picture has the wrong size");
  Image img(width, height);
  for (int y = 0; y < height; ++y) std::memcpy(img.row(y), mat.ptr(y), static_cast<size_t>(width) * 3);
  return img;
}

}  // namespace knotcast
