// Plain picture types of the public API: no OpenCV type crosses it.
#ifndef KNOTCAST_IMAGE_H_
#define KNOTCAST_IMAGE_H_

#include <cstddef>
#include <cstdint>
#include <vector>

namespace knotcast {

// A borrowed 8-bit BGR picture (OpenCV's channel order), rows `stride` bytes apart.
struct FrameView {
  const uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  std::ptrdiff_t stride = 0;  // bytes from one row to the next, >= 3 * width
};

// An owned, tightly packed 8-bit BGR picture.
struct Image {
  int width = 0;
  int height = 0;
  std::vector<uint8_t> pixels;  // width * height * 3 bytes, row-major BGR

  Image() = default;
  Image(int w, int h) : width(w), height(h), pixels(static_cast<size_t>(w) * h * 3, 0) {}
  bool empty() const { return pixels.empty(); }
  uint8_t* row(int y) { return pixels.data() + static_cast<size_t>(y) * width * 3; }
  const uint8_t* row(int y) const { return pixels.data() + static_cast<size_t>(y) * width * 3; }
  FrameView view() const { return FrameView{pixels.data(), width, height, static_cast<std::ptrdiff_t>(width) * 3}; }
};

// A control point in pixel coordinates; pixel centres are at integers.
struct Knot {
  float x = 0.f;
  float y = 0.f;
};
// Exactly the same position (knots a receiver got are exact fractions).
inline bool operator==(const Knot& a, const Knot& b) { return a.x == b.x && a.y == b.y; }
inline bool operator!=(const Knot& a, const Knot& b) { return !(a == b); }

}  // namespace knotcast

#endif  // KNOTCAST_IMAGE_H_
