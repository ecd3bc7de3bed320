// Still-image coding of characteristic views (WebP through OpenCV).
#ifndef KNOTCAST_CODEC_STILL_IMAGE_H_
#define KNOTCAST_CODEC_STILL_IMAGE_H_

#include <cstddef>
#include <cstdint>
#include <vector>

#include "knotcast/image.h"
#include "knotcast/status.h"

namespace knotcast {

enum class StillCodec : uint32_t { kWebP = 0 };

Result<std::vector<uint8_t>> EncodeStill(const Image& image, int quality);
// A quality near the highest whose size is at most `max_bytes` (quality 1 if
// none fits), found in a few encodes starting from *quality (0: 50). On return
// *quality holds the quality used.
Result<std::vector<uint8_t>> EncodeStillToSize(const Image& image, size_t max_bytes, int* quality);
// Decodes and checks that the picture is exactly width x height.
Result<Image> DecodeStill(const std::vector<uint8_t>& data, uint32_t codec, int width, int height);

constexpr int kMaxImageScale = 4;

// A view's picture, possibly coded at a reduced size: at a few hundred bytes a
// smaller picture enlarged again is closer to the original than a full-size
// one coded that coarsely.
struct CodedPicture {
  std::vector<uint8_t> bytes;
  int scale = 1;    // 1..kMaxImageScale
  int quality = 0;  // still-image quality used
};

// Where the last search ended: the next one starts there.
struct PictureHint {
  int quality = 0;  // 0: no guess
  int scale = 1;
};

// The size of the picture coded at 1/scale.
int ScaledSize(int size, int scale);
// Fits the picture into `max_bytes`, trying other scales while the budget
// forces a low quality (or allows a high one), and keeps the one closest to
// `picture` once enlarged (SSIM). `hint` starts the search and is updated.
Result<CodedPicture> EncodePicture(const Image& picture, size_t max_bytes, PictureHint* hint);
// Decodes a picture coded at 1/scale and enlarges it to width x height.
Result<Image> DecodePicture(const std::vector<uint8_t>& data, uint32_t codec, int scale, int width, int height);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_STILL_IMAGE_H_
