#include "still_image.h"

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
  int lo = 1, hi = 100, best_q = 1;
  std::vector<uint8_t> best;
  while (lo <= hi) {
    const int q = (lo + hi) / 2;
    auto r = EncodeStill(image, q);
    if (!r.ok()) return r.status();
    if (r->size() <= max_bytes) {
      best = std::move(r.value());
      best_q = q;
      lo = q + 1;
    } else {
      hi = q - 1;
    }
  }
  if (best.empty()) {
    auto r = EncodeStill(image, 1);
    if (!r.ok()) return r.status();
    best = std::move(r.value());
    best_q = 1;
  }
  if (quality) *quality = best_q;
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
