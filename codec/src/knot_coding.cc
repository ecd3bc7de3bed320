#include "knot_coding.h"

#include <algorithm>
#include <cstdlib>

#include "knotcast/stream.h"
#include "range_coder.h"

namespace knotcast {
namespace {

int BitsFor(int32_t limit) {
  int b = 1;
  while (b < 24 && (int64_t{1} << b) <= limit) ++b;
  return b;
}

// Contexts of the motion coder. Initial probabilities express that most knots
// do not move by a whole step in one frame; adaptation is fast because a
// packet holds only a few dozen knots and models start afresh in each packet
// (so a lost packet never desynchronises the next one).
struct MotionModels {
  BitModel span[kGolombModels];
  BitModel span_other{0.9};  // version 6: the span is not the stream's packet interval (seldom)
  BitModel view[kGolombModels];
  // Version 5: the packet shows another stored view (seldom). Version 5
  // started it at the wrong end, at 95 % likely, so that each packet paid
  // 4.3 bits for not switching; version 6 starts at 5 %.
  BitModel view_switch{0.05};
  BitModel any_motion{0.5};
  BitModel global{0.6};
  BitModel global_zero{0.5};
  BitModel global_sign{0.5};
  BitModel global_magnitude[kGolombModels];
  BitModel affine{0.7};
  BitModel linear_zero{0.4};
  BitModel linear_sign{0.5};
  BitModel linear_magnitude[kGolombModels];
  BitModel history{0.5};  // version 3: prediction from the decoded history
  BitModel velocity_zero{0.5};
  BitModel velocity_sign{0.8};
  BitModel velocity_magnitude[kGolombModels];
  BitModel acceleration_zero{0.2};  // usually absent
  BitModel acceleration_sign{0.5};
  BitModel acceleration_magnitude[kGolombModels];
  BitModel subspace_count[kGolombModels];
  BitModel subspace_zero{0.8};  // coefficients are seldom zero
  BitModel subspace_sign{0.5};
  BitModel subspace_magnitude[kGolombModels];
  BitModel tone{0.9};  // version 4: usually unchanged
  BitModel tone_zero{0.5};
  BitModel tone_sign{0.5};
  BitModel tone_magnitude[kGolombModels];
  // Context: did the previous knot (a spatial neighbour: knots are sorted by row) move.
  BitModel moved[2] = {BitModel(0.85), BitModel(0.5)};
  BitModel zero_x{0.5};
  BitModel zero_y{0.6};
  // Context: the sign of the previous knot's step on that axis (neighbours move together).
  BitModel sign[2][3] = {{BitModel(0.5), BitModel(0.7), BitModel(0.3)}, {BitModel(0.5), BitModel(0.7), BitModel(0.3)}};
  BitModel magnitude[2][kGolombModels];
  MotionModels() {
    for (auto& axis : magnitude)
      for (auto& m : axis) m = BitModel(0.7);
    for (auto& m : global_magnitude) m = BitModel(0.6);
    for (auto& m : linear_magnitude) m = BitModel(0.8);
    for (auto& m : span) m = BitModel(0.5);
    for (auto& m : view) m = BitModel(0.9);  // usually the first view
    for (auto& m : velocity_magnitude) m = BitModel(0.6);
    for (auto& m : acceleration_magnitude) m = BitModel(0.6);
    for (auto& m : subspace_count) m = BitModel(0.5);
    for (auto& m : subspace_magnitude) m = BitModel(0.85);  // coefficients are tens of steps
    for (auto& m : tone_magnitude) m = BitModel(0.7);
  }
  // Version 6: the flags start from how often they were set in the knot
  // packets of the development clips at 24 and 30 fps (776 packets at 8
  // kbit/s): a packet always moves something, predicts from the history in
  // 78 %, shares a step in 22 %, an affine motion in 2 %, switches views in 4 %.
  explicit MotionModels(uint32_t version) : MotionModels() {
    if (version < 6) return;
    view_switch = BitModel(0.95);
    any_motion = BitModel(0.05);
    history = BitModel(0.2);
    global = BitModel(0.78);
    affine = BitModel(0.97);
  }
};

// a / b rounded down; b > 0.
int64_t FloorDiv(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

int SignContext(int32_t previous) { return previous == 0 ? 0 : (previous > 0 ? 1 : 2); }

void EncodeSigned(RangeEncoder& rc, MotionModels& m, int axis, int sign_ctx, int32_t v) {
  rc.EncodeBit(m.sign[axis][sign_ctx], v < 0);
  rc.EncodeGolomb(m.magnitude[axis], static_cast<uint32_t>(std::abs(v)) - 1);
}

bool DecodeSigned(RangeDecoder& rc, MotionModels& m, int axis, int sign_ctx, int32_t* v) {
  const int negative = rc.DecodeBit(m.sign[axis][sign_ctx]);
  uint32_t mag;
  if (!rc.DecodeGolomb(m.magnitude[axis], &mag) || mag >= uint32_t(kMaxMotionSteps)) return false;
  *v = negative ? -int32_t(mag + 1) : int32_t(mag + 1);
  return true;
}

// A signed value that is often zero: zero flag, sign, Exp-Golomb magnitude.
void EncodeSignedOrZero(RangeEncoder& rc, BitModel& zero, BitModel& sign, BitModel* magnitude, int32_t v) {
  rc.EncodeBit(zero, v == 0);
  if (v == 0) return;
  rc.EncodeBit(sign, v < 0);
  rc.EncodeGolomb(magnitude, static_cast<uint32_t>(std::abs(v)) - 1);
}

bool DecodeSignedOrZero(RangeDecoder& rc, BitModel& zero, BitModel& sign, BitModel* magnitude, int32_t limit,
                        int32_t* v) {
  *v = 0;
  if (rc.DecodeBit(zero)) return true;
  const int negative = rc.DecodeBit(sign);
  uint32_t mag;
  if (!rc.DecodeGolomb(magnitude, &mag) || mag >= uint32_t(limit)) return false;
  *v = negative ? -int32_t(mag + 1) : int32_t(mag + 1);
  return true;
}

}  // namespace

bool CheckReference(const Motion& m, const MotionReference& ref, size_t count) {
  if ((m.velocity != 0 || m.acceleration != 0) && (!ref.last || ref.last->size() != count || ref.last_span == 0))
    return false;
  if (m.acceleration != 0 && (!ref.before || ref.before->size() != count || ref.before_span == 0)) return false;
  if (m.subspace.size() > ref.basis.size()) return false;
  for (size_t k = 0; k < m.subspace.size(); ++k)
    if (ref.basis[k].size() != 2 * count) return false;
  return true;
}

IntPoint PredictDisplacement(const Motion& m, const MotionReference& ref, size_t index, IntPoint position,
                             IntPoint centre, int step) {
  int64_t dx = int64_t(m.global.x) * step, dy = int64_t(m.global.y) * step;
  if (m.affine) {
    const int64_t rx = int64_t(position.x) - centre.x, ry = int64_t(position.y) - centre.y;
    constexpr int64_t half = int64_t{1} << (kAffineBits - 1);
    dx += (m.linear[0] * rx + m.linear[1] * ry + half) >> kAffineBits;  // floor division, the same everywhere
    dy += (m.linear[2] * rx + m.linear[3] * ry + half) >> kAffineBits;
  }
  if (m.velocity != 0 || m.acceleration != 0) {
    // (velocity L + acceleration (L - B)) / 4 with L and B the last two
    // motions scaled to this span, rounded once.
    const IntPoint& last = (*ref.last)[index];
    const IntPoint before = m.acceleration != 0 ? (*ref.before)[index] : IntPoint{};
    const int64_t ls = ref.last_span, bs = m.acceleration != 0 ? ref.before_span : 1;
    const int64_t den = 4 * ls * bs;
    const int64_t wl = int64_t(m.velocity + m.acceleration) * m.span * bs, wb = -int64_t(m.acceleration) * m.span * ls;
    dx += FloorDiv(2 * (wl * last.x + wb * before.x) + den, 2 * den);
    dy += FloorDiv(2 * (wl * last.y + wb * before.y) + den, 2 * den);
  }
  if (!m.subspace.empty()) {
    int64_t sx = 0, sy = 0;
    for (size_t k = 0; k < m.subspace.size(); ++k) {
      const int64_t c = int64_t(m.subspace[k]) * kSubspaceUnit * step;
      sx += c * ref.basis[k][2 * index];
      sy += c * ref.basis[k][2 * index + 1];
    }
    constexpr int64_t half = int64_t{1} << (kBasisBits - 1);
    dx += (sx + half) >> kBasisBits;
    dy += (sy + half) >> kBasisBits;
  }
  return IntPoint{static_cast<int32_t>(std::clamp<int64_t>(dx, -(1 << 24), 1 << 24)),
                  static_cast<int32_t>(std::clamp<int64_t>(dy, -(1 << 24), 1 << 24))};
}

namespace {

// The coarsest grid, 2^bits eighths apart from `offset`, that every value lies on.
struct KnotGrid {
  int bits = 0;
  int32_t offset = 0;
};

KnotGrid GridOf(const std::vector<int32_t>& values) {
  if (values.empty()) return {};
  for (int bits = kMaxKnotGridBits; bits > 0; --bits) {
    const int32_t mask = (1 << bits) - 1;
    const int32_t offset = values[0] & mask;
    if (std::all_of(values.begin(), values.end(), [&](int32_t v) { return (v & mask) == offset; })) return {bits, offset};
  }
  return {};
}

void EncodeGrid(RangeEncoder& rc, const KnotGrid& g) {
  rc.EncodeRaw(static_cast<uint32_t>(g.bits), 3);
  if (g.bits > 0) rc.EncodeRaw(static_cast<uint32_t>(g.offset), g.bits);
}

bool DecodeGrid(RangeDecoder& rc, int32_t limit, KnotGrid* g) {
  g->bits = static_cast<int>(rc.DecodeRaw(3));
  if (g->bits > kMaxKnotGridBits) return false;
  g->offset = g->bits > 0 ? static_cast<int32_t>(rc.DecodeRaw(g->bits)) : 0;
  return g->offset <= limit;
}

}  // namespace

std::vector<uint8_t> EncodeViewKnots(const std::vector<IntPoint>& knots, int32_t limit_x, int32_t limit_y,
                                     uint32_t version) {
  RangeEncoder rc;
  BitModel dy[kGolombModels];
  for (auto& m : dy) m = BitModel(0.5);
  KnotGrid gx, gy;
  if (version >= 6) {
    std::vector<int32_t> xs, ys;
    for (const IntPoint& k : knots) xs.push_back(k.x), ys.push_back(k.y);
    gx = GridOf(xs), gy = GridOf(ys);
    EncodeGrid(rc, gx), EncodeGrid(rc, gy);
  }
  const int xbits = BitsFor((limit_x - gx.offset) >> gx.bits);
  int32_t prev_y = gy.offset;
  for (const IntPoint& k : knots) {
    rc.EncodeGolomb(dy, static_cast<uint32_t>((k.y - prev_y) >> gy.bits));
    rc.EncodeRaw(static_cast<uint32_t>((k.x - gx.offset) >> gx.bits), xbits);
    prev_y = k.y;
  }
  (void)limit_y;
  return rc.Finish();
}

Result<std::vector<IntPoint>> DecodeViewKnots(const std::vector<uint8_t>& data, size_t count, int32_t limit_x,
                                              int32_t limit_y, uint32_t version) {
  RangeDecoder rc(data.data(), data.size());
  BitModel dy[kGolombModels];
  for (auto& m : dy) m = BitModel(0.5);
  KnotGrid gx, gy;
  if (version >= 6 && (!DecodeGrid(rc, limit_x, &gx) || !DecodeGrid(rc, limit_y, &gy)))
    return Corrupt("view knots: bad grid");
  const int xbits = BitsFor((limit_x - gx.offset) >> gx.bits);
  std::vector<IntPoint> knots;
  knots.reserve(count);
  int64_t y = gy.offset;
  for (size_t i = 0; i < count; ++i) {
    uint32_t d;
    if (!rc.DecodeGolomb(dy, &d)) return Corrupt("view knots: bad code");
    y += int64_t(d) << gy.bits;
    const int64_t x = (int64_t(rc.DecodeRaw(xbits)) << gx.bits) + gx.offset;
    if (y > limit_y || x > limit_x) return Corrupt("view knots: knot outside the picture");
    knots.push_back(IntPoint{int32_t(x), int32_t(y)});
  }
  return knots;
}

std::vector<uint8_t> EncodeMotion(const Motion& motion, uint32_t version, uint32_t shown_view, uint32_t nominal_span) {
  RangeEncoder rc;
  MotionModels m(version);
  rc.EncodeRaw(motion.sequence & ((1u << kSequenceBits) - 1), kSequenceBits);
  const uint32_t span = std::clamp<uint32_t>(motion.span, 1, kMaxSpan);
  const bool nominal = version >= 6 && nominal_span != 0;
  if (nominal) rc.EncodeBit(m.span_other, span != nominal_span);
  if (!nominal || span != nominal_span) rc.EncodeGolomb(m.span, span - 1);
  const uint32_t view = std::min<uint32_t>(motion.view_id, kMaxViews - 1);
  if (version >= 5) {
    rc.EncodeBit(m.view_switch, view != shown_view);
    if (view != shown_view) rc.EncodeGolomb(m.view, view);
  } else {
    rc.EncodeGolomb(m.view, view);
  }
  if (version >= 4) {
    rc.EncodeBit(m.tone, motion.tone);
    if (motion.tone)
      for (int c = 0; c < 3; ++c) {
        EncodeSignedOrZero(rc, m.tone_zero, m.tone_sign, m.tone_magnitude, std::clamp(motion.gain[c], -kMaxToneGain, kMaxToneGain));
        EncodeSignedOrZero(rc, m.tone_zero, m.tone_sign, m.tone_magnitude,
                           std::clamp(motion.offset[c], -kMaxToneOffset, kMaxToneOffset));
      }
  }
  const bool predicted = version >= 3 && UsesHistory(motion);
  bool any = motion.global.x != 0 || motion.global.y != 0 || motion.affine || predicted;
  for (const IntPoint& s : motion.steps) any |= (s.x != 0 || s.y != 0);
  rc.EncodeBit(m.any_motion, any);
  if (any) {
    const bool global = motion.global.x != 0 || motion.global.y != 0;
    rc.EncodeBit(m.global, global);
    if (global) {
      EncodeSignedOrZero(rc, m.global_zero, m.global_sign, m.global_magnitude, motion.global.x);
      EncodeSignedOrZero(rc, m.global_zero, m.global_sign, m.global_magnitude, motion.global.y);
    }
    rc.EncodeBit(m.affine, motion.affine);
    if (motion.affine)
      for (int32_t l : motion.linear) EncodeSignedOrZero(rc, m.linear_zero, m.linear_sign, m.linear_magnitude, l);
    if (version >= 3) {
      rc.EncodeBit(m.history, predicted);
      if (predicted) {
        EncodeSignedOrZero(rc, m.velocity_zero, m.velocity_sign, m.velocity_magnitude, motion.velocity);
        EncodeSignedOrZero(rc, m.acceleration_zero, m.acceleration_sign, m.acceleration_magnitude, motion.acceleration);
        rc.EncodeGolomb(m.subspace_count, static_cast<uint32_t>(std::min(motion.subspace.size(), kMaxSubspace)));
        for (size_t k = 0; k < std::min(motion.subspace.size(), kMaxSubspace); ++k)
          EncodeSignedOrZero(rc, m.subspace_zero, m.subspace_sign, m.subspace_magnitude, motion.subspace[k]);
      }
    }
    int prev_moved = 0;
    IntPoint prev{};  // the last non-zero step on each axis
    for (const IntPoint& s : motion.steps) {
      const int moved = s.x != 0 || s.y != 0;
      rc.EncodeBit(m.moved[prev_moved], moved);
      prev_moved = moved;
      if (!moved) continue;
      rc.EncodeBit(m.zero_x, s.x == 0);
      if (s.x != 0) EncodeSigned(rc, m, 0, SignContext(prev.x), s.x), prev.x = s.x;
      if (s.x != 0) rc.EncodeBit(m.zero_y, s.y == 0);  // when x is 0, y cannot be
      if (s.y != 0) EncodeSigned(rc, m, 1, SignContext(prev.y), s.y), prev.y = s.y;
    }
  }
  return rc.Finish();
}

Result<uint32_t> PeekMotionView(const uint8_t* data, size_t size, uint32_t version, uint32_t shown_view,
                                uint32_t nominal_span) {
  auto m = DecodeMotion(data, size, 0, version, shown_view, /*header_only=*/true, nominal_span);
  if (!m.ok()) return m.status();
  return m->view_id;
}

Result<uint32_t> PeekMotionSpan(const uint8_t* data, size_t size, uint32_t version, uint32_t nominal_span) {
  auto m = DecodeMotion(data, size, 0, version, 0, /*header_only=*/true, nominal_span);
  if (!m.ok()) return m.status();
  return m->span;
}

Result<Motion> DecodeMotion(const uint8_t* data, size_t size, size_t count, uint32_t version, uint32_t shown_view,
                            bool header_only, uint32_t nominal_span) {
  RangeDecoder rc(data, size);
  MotionModels m(version);
  Motion motion;
  motion.sequence = rc.DecodeRaw(kSequenceBits);
  if (version >= 6 && nominal_span > kMaxSpan) return Corrupt("motion packet: nominal span out of range");
  if (version >= 6 && nominal_span != 0 && !rc.DecodeBit(m.span_other)) {
    motion.span = nominal_span;
  } else {
    uint32_t span;
    if (!rc.DecodeGolomb(m.span, &span) || span >= kMaxSpan) return Corrupt("motion packet: span out of range");
    motion.span = span + 1;
  }
  if (version >= 5 && !rc.DecodeBit(m.view_switch)) {
    motion.view_id = shown_view;
  } else if (!rc.DecodeGolomb(m.view, &motion.view_id) || motion.view_id >= uint32_t(kMaxViews)) {
    return Corrupt("motion packet: view out of range");
  }
  if (header_only) return motion;
  if (version >= 4 && (motion.tone = rc.DecodeBit(m.tone)))
    for (int c = 0; c < 3; ++c)
      if (!DecodeSignedOrZero(rc, m.tone_zero, m.tone_sign, m.tone_magnitude, kMaxToneGain, &motion.gain[c]) ||
          !DecodeSignedOrZero(rc, m.tone_zero, m.tone_sign, m.tone_magnitude, kMaxToneOffset, &motion.offset[c]))
        return Corrupt("motion packet: bad tone");
  motion.steps.assign(count, IntPoint{});
  if (rc.DecodeBit(m.any_motion)) {
    if (rc.DecodeBit(m.global)) {
      if (!DecodeSignedOrZero(rc, m.global_zero, m.global_sign, m.global_magnitude, kMaxMotionSteps, &motion.global.x) ||
          !DecodeSignedOrZero(rc, m.global_zero, m.global_sign, m.global_magnitude, kMaxMotionSteps, &motion.global.y))
        return Corrupt("motion packet: bad code");
    }
    motion.affine = rc.DecodeBit(m.affine);
    if (motion.affine)
      for (int32_t& l : motion.linear)
        if (!DecodeSignedOrZero(rc, m.linear_zero, m.linear_sign, m.linear_magnitude, kMaxAffine, &l))
          return Corrupt("motion packet: bad code");
    if (version >= 3 && rc.DecodeBit(m.history)) {
      uint32_t k;
      if (!DecodeSignedOrZero(rc, m.velocity_zero, m.velocity_sign, m.velocity_magnitude, kMaxVelocity,
                              &motion.velocity) ||
          !DecodeSignedOrZero(rc, m.acceleration_zero, m.acceleration_sign, m.acceleration_magnitude, kMaxVelocity,
                              &motion.acceleration) ||
          !rc.DecodeGolomb(m.subspace_count, &k) || k > kMaxSubspace)
        return Corrupt("motion packet: bad prediction fields");
      motion.subspace.resize(k);
      for (int32_t& c : motion.subspace)
        if (!DecodeSignedOrZero(rc, m.subspace_zero, m.subspace_sign, m.subspace_magnitude, kMaxMotionSteps, &c))
          return Corrupt("motion packet: bad code");
    }
    int prev_moved = 0;
    IntPoint prev{};
    for (IntPoint& s : motion.steps) {
      const int moved = rc.DecodeBit(m.moved[prev_moved]);
      prev_moved = moved;
      if (!moved) continue;
      const bool x_zero = rc.DecodeBit(m.zero_x);
      if (!x_zero && !DecodeSigned(rc, m, 0, SignContext(prev.x), &s.x)) return Corrupt("motion packet: bad code");
      if (!x_zero) prev.x = s.x;
      const bool y_zero = x_zero ? false : rc.DecodeBit(m.zero_y);
      if (!y_zero && !DecodeSigned(rc, m, 1, SignContext(prev.y), &s.y)) return Corrupt("motion packet: bad code");
      if (!y_zero) prev.y = s.y;
    }
  }
  return motion;
}

}  // namespace knotcast
