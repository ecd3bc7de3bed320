// Entropy coding of knots: absolute positions of a view's knots, and the
// quantised motion of every knot from one frame to the next. Positions are
// integers in 1/8 pixel.
#ifndef KNOTCAST_CODEC_KNOT_CODING_H_
#define KNOTCAST_CODEC_KNOT_CODING_H_

#include <cstdint>
#include <vector>

#include "knotcast/status.h"
#include "mesh.h"

namespace knotcast {

constexpr int kSubpixel = 8;           // knot coordinates are in 1/kSubpixel pixel
constexpr int kSequenceBits = 4;       // frame counter carried by motion packets
constexpr int32_t kMaxMotionSteps = 1 << 16;

// Knots sorted by (y, x); each coordinate in [0, limit_x] x [0, limit_y].
std::vector<uint8_t> EncodeViewKnots(const std::vector<IntPoint>& knots, int32_t limit_x, int32_t limit_y);
Result<std::vector<IntPoint>> DecodeViewKnots(const std::vector<uint8_t>& data, size_t count, int32_t limit_x,
                                              int32_t limit_y);

// Motion of every knot in quantiser steps: prediction + global + steps[i],
// where the prediction is 0 or, with `repeat`, the knot's motion in the
// previous frame (velocity), and `global` is shared by all knots (a pan or a
// head moving as a whole).
struct Motion {
  uint32_t sequence = 0;          // frame number mod 2^kSequenceBits
  std::vector<IntPoint> steps;    // per knot residual, in quantiser steps
  bool repeat = false;
  IntPoint global{};
};

std::vector<uint8_t> EncodeMotion(const Motion& motion);
Result<Motion> DecodeMotion(const uint8_t* data, size_t size, size_t count);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_KNOT_CODING_H_
