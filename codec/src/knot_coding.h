// Entropy coding of knots: absolute positions of a view's knots, and the
// quantised motion of every knot from one frame to the next. Positions are
// integers in 1/8 pixel.
#ifndef KNOTCAST_CODEC_KNOT_CODING_H_
#define KNOTCAST_CODEC_KNOT_CODING_H_

#include <cstdint>
#include <vector>

#include "knotcast/status.h"
#include "knotcast/stream.h"
#include "motion_history.h"
#include "mesh.h"

namespace knotcast {

constexpr int kSubpixel = 8;           // knot coordinates are in 1/kSubpixel pixel
constexpr int kSequenceBits = 4;       // frame counter carried by motion packets
constexpr int32_t kMaxMotionSteps = 1 << 16;

// Knots sorted by (y, x); each coordinate in [0, limit_x] x [0, limit_y].
// From version 6 each axis first says the grid its coordinates lie on
// (steps of 1, 2, 4, 8 or 16 and an offset): a freshly seeded view's knots
// sit on whole pixels, and their eighths cost nothing.
std::vector<uint8_t> EncodeViewKnots(const std::vector<IntPoint>& knots, int32_t limit_x, int32_t limit_y,
                                     uint32_t version = kBitstreamVersion);
Result<std::vector<IntPoint>> DecodeViewKnots(const std::vector<uint8_t>& data, size_t count, int32_t limit_x,
                                              int32_t limit_y, uint32_t version = kBitstreamVersion);
constexpr int kMaxKnotGridBits = 4;  // a grid step of at most 16 eighths: two pixels

constexpr int kAffineBits = 12;
constexpr uint32_t kMaxSpan = 16;  // frames a knot packet may span; affine coefficients are in 1/2^kAffineBits

// Motion of every knot: a predicted displacement plus steps[i] quantiser
// steps. The prediction is `global` steps shared by all knots (a pan) and,
// with `affine`, a linear map of the knot's position about the picture centre
// (zoom, rotation, shear: a head turning or leaning). It depends on nothing
// but the packet and the knots' positions, so a lost packet costs one frame's
// motion and never desynchronises the packets after it.
// What a packet's prediction may draw on besides the knots' positions: what
// both sides decoded before (motion_history.h). Empty when there is none.
struct MotionReference {
  const std::vector<IntPoint>* last = nullptr;  // the previous packet's displacement of each knot
  uint32_t last_span = 1;                       // and the frames it spanned
  const std::vector<IntPoint>* before = nullptr;  // the packet's before that, for the second-order term
  uint32_t before_span = 1;
  std::vector<std::vector<int32_t>> basis;      // principal directions, 2 per knot, in 1/2^kBasisBits
};

struct Motion {
  uint32_t sequence = 0;          // frame number mod 2^kSequenceBits
  uint32_t view_id = 0;           // the view shown from this packet on, < kMaxViews; from version 5 it
                                  // may be another view of the same knots in the receiver's memory
  uint32_t span = 1;              // frames until the knots arrive where this packet puts them, 1..kMaxSpan;
                                  // the receiver in-betweens the frames before (empty records)
  std::vector<IntPoint> steps;    // per knot residual, in quantiser steps
  IntPoint global{};
  bool affine = false;
  int32_t linear[4] = {0, 0, 0, 0};  // dx = (l0 rx + l1 ry) / 4096, dy = (l2 rx + l3 ry) / 4096
  // Bitstream version 3 on: the previous motion, scaled to this span, times
  // velocity / 4; its change since the motion before (scaled alike) times
  // acceleration / 4 (a second-order predictor); and subspace[k] x
  // kSubspaceUnit steps along basis vector k.
  int32_t velocity = 0;
  int32_t acceleration = 0;
  std::vector<int32_t> subspace;
  // Bitstream version 4 on: with `tone`, the picture's colours from this
  // packet on are (128 + gain[c]) / 128 x the warped view + offset[c] per
  // channel (B, G, R): webcam exposure and white balance drifting. Without,
  // the tone stays as it was; keyframes and view updates reset it.
  bool tone = false;
  int32_t gain[3] = {0, 0, 0};
  int32_t offset[3] = {0, 0, 0};
};
constexpr int32_t kMaxToneGain = 64;    // factor 0.5 .. 1.5
constexpr int32_t kMaxToneOffset = 64;  // grey levels
constexpr int32_t kMaxVelocity = 16;  // quarters: at most 4 times the previous motion
constexpr int32_t kSubspaceUnit = 2;  // a coefficient step moves a knot by about step x 2 / sqrt(2 x knots)
constexpr int32_t kMaxAffine = 1 << 14;  // |linear| <= 4: a knot cannot move further than 4x its radius

// The predicted displacement (1/8 pixel) of knot `index` at `position`;
// `centre` is the picture centre. Integer arithmetic, so encoder and decoder
// agree exactly. `ref` must hold what the motion uses (CheckReference).
IntPoint PredictDisplacement(const Motion& m, const MotionReference& ref, size_t index, IntPoint position,
                             IntPoint centre, int step);
// Whether `m` predicts from the decoded history (velocity, acceleration or
// the subspace), which a knot refresh must not.
inline bool UsesHistory(const Motion& m) { return m.velocity != 0 || m.acceleration != 0 || !m.subspace.empty(); }
// Whether `ref` holds what `m` predicts from, for `count` knots.
bool CheckReference(const Motion& m, const MotionReference& ref, size_t count);

// `version` is the stream's bitstream version: before 3 a packet has no
// velocity or subspace fields, before 4 no tone.
// From version 5 the view is coded as whether it differs from `shown_view`,
// the view the receiver shows before the packet (and which one when it does).
// From version 6 the span is coded as whether it is `nominal_span`, the
// stream's packet interval (StreamInfo::packet_interval; 0: none), and the
// flags start from how often they are set.
std::vector<uint8_t> EncodeMotion(const Motion& motion, uint32_t version = kBitstreamVersion, uint32_t shown_view = 0,
                                  uint32_t nominal_span = 0);
Result<Motion> DecodeMotion(const uint8_t* data, size_t size, size_t count, uint32_t version = kBitstreamVersion,
                            uint32_t shown_view = 0, bool header_only = false,  // header_only: up to the view
                            uint32_t nominal_span = 0);
// The view a motion packet names, read before its knots (whose count depends on the view).
Result<uint32_t> PeekMotionView(const uint8_t* data, size_t size, uint32_t version, uint32_t shown_view,
                                uint32_t nominal_span = 0);
// The frames a motion packet spans, read from its first bits (a .kc file's
// reader: from version 6 a knot record implies the empty records after it).
Result<uint32_t> PeekMotionSpan(const uint8_t* data, size_t size, uint32_t version, uint32_t nominal_span);

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_KNOT_CODING_H_
