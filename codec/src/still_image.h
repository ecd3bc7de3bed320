// Still-image coding of characteristic views: WebP through OpenCV, or one AV1
// intra frame through libaom (its OBUs alone, no AVIF container: at a few
// hundred bytes the container's ~300 bytes would eat the saving).
#ifndef KNOTCAST_CODEC_STILL_IMAGE_H_
#define KNOTCAST_CODEC_STILL_IMAGE_H_

#include <cstddef>
#include <cstdint>
#include <vector>

#include "knotcast/image.h"
#include "knotcast/status.h"

namespace knotcast {

enum class StillCodec : uint32_t { kWebP = 0, kAv1 = 1 };
constexpr uint32_t kStillCodecCount = 2;

// AV1: 4:2:0, 8 bits, BT.601 as OpenCV converts it, libaom's all-intra mode
// at this speed (0 slowest .. 9 fastest), one thread.
constexpr int kAv1Speed = 6;

// `quality` 1..100, higher is better (AV1: quantiser 63 - 63 (quality - 1) / 99).
Result<std::vector<uint8_t>> EncodeStill(const Image& image, int quality, StillCodec codec = StillCodec::kWebP);
// A quality near the highest whose size is at most `max_bytes` (quality 1 if
// none fits), found in a few encodes starting from *quality (0: 50). On return
// *quality holds the quality used.
Result<std::vector<uint8_t>> EncodeStillToSize(const Image& image, size_t max_bytes, int* quality,
                                               StillCodec codec = StillCodec::kWebP);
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
Result<CodedPicture> EncodePicture(const Image& picture, size_t max_bytes, PictureHint* hint,
                                   StillCodec codec = StillCodec::kWebP);
// The picture at 1/scale (ScaledSize of each side), each pixel the rounded
// mean of its scale x scale block: integers only, so that both sides of a
// stream shrink a picture they hold to the same one.
Image Shrink(const Image& picture, int scale);
// A picture coded at 1/scale enlarged to width x height, bit-exact everywhere.
Image EnlargePicture(const Image& small, int width, int height);
// 1 - SSIM of the luma (Gaussian window), measured at most 360 pixels wide:
// how pictures coded different ways are ranked against the frame.
double Dissimilarity(const Image& a, const Image& b);

// Decodes a picture coded at 1/scale and enlarges it to width x height.
Result<Image> DecodePicture(const std::vector<uint8_t>& data, uint32_t codec, int scale, int width, int height);

// A view update: the next picture coded as one AV1 inter frame predicted from
// a reference both sides hold (the picture the receiver shows), so it costs
// only what the warp got wrong. `setup` is a flat AV1 keyframe of the same
// size that starts a decoder (AV1 cannot begin with an inter frame); the
// same settings always give the same setup, so a receiver keeps the one it
// was sent and a sender sends it once per view.
struct InterPicture {
  std::vector<uint8_t> setup;
  std::vector<uint8_t> frame;
};
// The realtime encoder at this speed: an update is coded while a call runs.
constexpr int kAv1InterSpeed = 6;
// The quantiser (0-63) of every update's set-up, whatever the update's
// quality: the set-up depends on the picture size alone.
constexpr int kSetupQuantiser = 63;
// Pictures of at most this many pixels have an update mode (the reference
// is copied into all eight AV1 reference slots per update).
constexpr int64_t kMaxInterPixels = int64_t(4096) * 4096;

// Up to kMaxExtraReferences more pictures both sides hold (another stored
// view, warped alike) that the frame may predict from too, block by block.
constexpr size_t kMaxExtraReferences = 1;
// Frames an update's set-up may hold: the flat keyframe, and the frames that
// give the extra reference's slot a buffer of its own.
constexpr int kMaxSetupFrames = 3;
Result<InterPicture> EncodeInter(const Image& reference, const Image& target, int quality,
                                 const std::vector<Image>& extra_references = {});
// `reference` is the picture the receiver shows; the result is what it shows next.
Result<Image> DecodeInter(const std::vector<uint8_t>& setup, const std::vector<uint8_t>& frame, const Image& reference,
                          const std::vector<Image>& extra_references = {});

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_STILL_IMAGE_H_
