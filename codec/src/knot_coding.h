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

constexpr int kAffineBits = 12;
constexpr uint32_t kMaxSpan = 16;  // affine coefficients are in 1/4096

// Motion of every knot: a predicted displacement plus steps[i] quantiser
// steps. The prediction is `global` steps shared by all knots (a pan) and,
// with `affine`, a linear map of the knot's position about the picture centre
// (zoom, rotation, shear: a head turning or leaning). It depends on nothing
// but the packet and the knots' positions, so a lost packet costs one frame's
// motion and never desynchronises the packets after it.
struct Motion {
  uint32_t sequence = 0;          // frame number mod 2^kSequenceBits
  uint32_t view_id = 0;           // the view whose knots move, < kMaxViews
  uint32_t span = 1;              // frames until the knots arrive where this packet puts them, 1..kMaxSpan;
                                  // the receiver in-betweens the frames before (empty records)
  std::vector<IntPoint> steps;    // per knot residual, in quantiser steps
  IntPoint global{};
  bool affine = false;
  int32_t linear[4] = {0, 0, 0, 0};  // dx = (l0 rx + l1 ry) / 4096, dy = (l2 rx + l3 ry) / 4096
};
constexpr int32_t kMaxAffine = 1 << 14;  // |linear| <= 4: a knot cannot move further than 4x its radius

// The predicted displacement (1/8 pixel) of a knot at `position`; `centre`
// is the picture centre. Integer arithmetic, so encoder and decoder agree exactly.
IntPoint PredictDisplacement(const Motion& m, IntPoint position, IntPoint centre, int step);

std::vector<uint8_t> EncodeMotion(const Motion& motion);
Result<Motion> DecodeMotion(const uint8_t* data, size_t size, size_t count);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_KNOT_CODING_H_
