// Knot coding: view knot positions and per-frame motion round-trip exactly,
// and garbage never crashes the decoders nor yields values out of range.
#include "knot_coding.h"
#include "knotcast/stream.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

namespace knotcast {
namespace {

std::vector<IntPoint> SortedKnots(std::mt19937& rng, size_t n, int32_t lx, int32_t ly) {
  std::vector<IntPoint> k(n);
  for (IntPoint& p : k) {
    p.x = static_cast<int32_t>(rng() % (uint32_t(lx) + 1));
    p.y = static_cast<int32_t>(rng() % (uint32_t(ly) + 1));
    if (rng() % 16 == 0) p.x = (rng() & 1) ? lx : 0;  // on the limits
    if (rng() % 16 == 0) p.y = (rng() & 1) ? ly : 0;
  }
  std::sort(k.begin(), k.end(), [](IntPoint a, IntPoint b) { return a.y != b.y ? a.y < b.y : a.x < b.x; });
  return k;
}

void ExpectSame(const std::vector<IntPoint>& a, const std::vector<IntPoint>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].x, b[i].x) << "knot " << i;
    ASSERT_EQ(a[i].y, b[i].y) << "knot " << i;
  }
}

TEST(KnotCodingTest, ViewKnotsRoundTrip) {
  std::mt19937 rng(1);
  const std::pair<int32_t, int32_t> limits[] = {{15 * 8, 15 * 8}, {239 * 8, 175 * 8}, {1279 * 8, 719 * 8},
                                                {8191 * 8, 8191 * 8}, {8191 * 8, 15 * 8}, {1, 1}};
  for (const auto& [lx, ly] : limits) {
    for (size_t n : {0, 1, 2, 5, 48, 200, 1024}) {
      const auto knots = SortedKnots(rng, n, lx, ly);
      const auto data = EncodeViewKnots(knots, lx, ly);
      auto back = DecodeViewKnots(data, n, lx, ly);
      ASSERT_TRUE(back.ok()) << back.status().message() << " (" << n << " knots, limits " << lx << "x" << ly << ")";
      ExpectSame(knots, back.value());
      if (HasFatalFailure()) return;
    }
  }
}

TEST(KnotCodingTest, ViewKnotsDuplicatesAndCorners) {
  const int32_t lx = 239 * 8, ly = 175 * 8;
  const std::vector<IntPoint> knots = {{0, 0}, {0, 0}, {lx, 0}, {5, 7}, {5, 7}, {5, 7}, {0, ly}, {lx, ly}, {lx, ly}};
  auto back = DecodeViewKnots(EncodeViewKnots(knots, lx, ly), knots.size(), lx, ly);
  ASSERT_TRUE(back.ok()) << back.status().message();
  ExpectSame(knots, back.value());
}

TEST(KnotCodingTest, ViewKnotsCompact) {
  // 48 knots on a 240x176 picture: x takes 11 raw bits, y a small Golomb
  // delta; the whole set should be well under 3 bytes a knot.
  std::mt19937 rng(2);
  const auto knots = SortedKnots(rng, 48, 239 * 8, 175 * 8);
  EXPECT_LE(EncodeViewKnots(knots, 239 * 8, 175 * 8).size(), 48u * 3);
}

TEST(KnotCodingTest, ViewKnotsOnAGridCostLessFromVersionSix) {
  // Seeded knots sit on whole pixels (240x176) or on every other pixel's
  // centre (a picture seeded at half size); tracked ones anywhere. Each
  // comes back the same in versions 5 and 6, and version 6 drops the
  // eighths a grid makes certain.
  std::mt19937 rng(5);
  const int32_t lx = 239 * 8, ly = 175 * 8;
  for (const auto& [step, offset] : std::vector<std::pair<int32_t, int32_t>>{{1, 0}, {8, 0}, {16, 4}, {2, 1}}) {
    std::vector<IntPoint> knots = SortedKnots(rng, 64, lx, ly);
    for (IntPoint& k : knots) {
      k.x = std::min((k.x / step) * step + offset, lx - (lx - offset) % step);
      k.y = std::min((k.y / step) * step + offset, ly - (ly - offset) % step);
    }
    std::sort(knots.begin(), knots.end(), [](IntPoint a, IntPoint b) { return a.y != b.y ? a.y < b.y : a.x < b.x; });
    size_t size[7] = {};
    for (uint32_t version : {5u, 6u}) {
      const auto data = EncodeViewKnots(knots, lx, ly, version);
      size[version] = data.size();
      auto back = DecodeViewKnots(data, knots.size(), lx, ly, version);
      ASSERT_TRUE(back.ok()) << back.status().message();
      ExpectSame(knots, back.value());
    }
    if (step == 1) {
      EXPECT_LE(size[6], size[5] + 1) << "off the grid: one byte more at most";
    } else if (step == 8) {
      EXPECT_LE(size[6] + 40, size[5]) << "whole pixels: 6 bits a knot fewer";
    } else if (step == 16) {
      EXPECT_LE(size[6] + 40, size[5]) << "every other pixel: more than 6 bits fewer";
    }
  }
}

TEST(KnotCodingTest, ViewKnotsGarbageStaysInRange) {
  std::mt19937 rng(3);
  int errors = 0, decoded = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    std::vector<uint8_t> data(rng() % 80);
    for (uint8_t& b : data) b = static_cast<uint8_t>(rng());
    if (trial % 4 == 0) std::fill(data.begin(), data.end(), uint8_t(0xFF));
    const size_t count = rng() % 1025;
    const int32_t lx = 16 + rng() % (8191 * 8), ly = 16 + rng() % (8191 * 8);
    auto r = DecodeViewKnots(data, count, lx, ly);
    if (!r.ok()) {
      EXPECT_EQ(r.status().code(), StatusCode::kCorrupt);
      ++errors;
      continue;
    }
    ++decoded;
    ASSERT_EQ(r->size(), count);
    int32_t prev_y = 0;
    for (const IntPoint& p : r.value()) {
      ASSERT_GE(p.x, 0);
      ASSERT_LE(p.x, lx);
      ASSERT_GE(p.y, prev_y) << "decoded knots must be sorted by y";
      ASSERT_LE(p.y, ly);
      prev_y = p.y;
    }
  }
  EXPECT_GT(errors, 0);
  EXPECT_GT(decoded, 0);
}

Motion RandomMotion(std::mt19937& rng, size_t n, int style) {
  Motion m;
  m.sequence = rng() % (1u << kSequenceBits);
  m.span = 1 + rng() % kMaxSpan;
  m.view_id = rng() % kMaxViews;
  m.steps.resize(n);
  auto step = [&]() -> int32_t {
    switch (style) {
      case 0: return 0;
      case 1: return (rng() % 5 == 0) ? static_cast<int32_t>(rng() % 5) - 2 : 0;           // typical: mostly still
      case 2: return static_cast<int32_t>(rng() % 201) - 100;                             // busy
      default: return static_cast<int32_t>(rng() % (2 * kMaxMotionSteps + 1)) - kMaxMotionSteps;  // the limits
    }
  };
  for (IntPoint& s : m.steps) s = IntPoint{step(), step()};
  if (style == 3 && n > 1) {
    m.steps[0] = IntPoint{kMaxMotionSteps, -kMaxMotionSteps};
    m.steps[1] = IntPoint{0, kMaxMotionSteps};
  }
  if (rng() % 3 == 0)
    m.global = IntPoint{static_cast<int32_t>(rng() % 21) - 10, static_cast<int32_t>(rng() % 21) - 10};
  if (style == 3 && rng() % 2) m.global = IntPoint{-kMaxMotionSteps, kMaxMotionSteps};
  m.affine = rng() % 3 == 0;
  if (m.affine)
    for (int32_t& l : m.linear)
      l = style == 3 ? ((rng() & 1) ? kMaxAffine : -kMaxAffine) : static_cast<int32_t>(rng() % 81) - 40;
  if (rng() % 3 == 0)
    m.velocity = style == 3 ? ((rng() & 1) ? kMaxVelocity : -kMaxVelocity) : static_cast<int32_t>(rng() % 9) - 2;
  if (rng() % 4 == 0)
    m.acceleration = style == 3 ? ((rng() & 1) ? kMaxVelocity : -kMaxVelocity) : static_cast<int32_t>(rng() % 7) - 3;
  if (rng() % 3 == 0) {
    m.subspace.resize(rng() % (kMaxSubspace + 1));
    for (int32_t& c : m.subspace)
      c = style == 3 ? ((rng() & 1) ? kMaxMotionSteps : -kMaxMotionSteps) : static_cast<int32_t>(rng() % 121) - 60;
  }
  if (rng() % 4 == 0) {
    m.tone = true;
    for (int c = 0; c < 3; ++c) {
      m.gain[c] = style == 3 ? ((rng() & 1) ? kMaxToneGain : -kMaxToneGain) : static_cast<int32_t>(rng() % 21) - 10;
      m.offset[c] = style == 3 ? ((rng() & 1) ? kMaxToneOffset : -kMaxToneOffset) : static_cast<int32_t>(rng() % 11) - 5;
    }
  }
  return m;
}

void ExpectSameMotion(const Motion& a, const Motion& b) {
  EXPECT_EQ(a.sequence, b.sequence);
  EXPECT_EQ(a.span, b.span);
  EXPECT_EQ(a.view_id, b.view_id);
  EXPECT_EQ(a.global.x, b.global.x);
  EXPECT_EQ(a.global.y, b.global.y);
  EXPECT_EQ(a.affine, b.affine);
  for (int k = 0; k < 4; ++k) EXPECT_EQ(a.linear[k], b.linear[k]) << "linear " << k;
  EXPECT_EQ(a.velocity, b.velocity);
  EXPECT_EQ(a.acceleration, b.acceleration);
  EXPECT_EQ(a.subspace, b.subspace);
  EXPECT_EQ(a.tone, b.tone);
  for (int c = 0; c < 3; ++c) {
    EXPECT_EQ(a.gain[c], b.gain[c]) << "gain " << c;
    EXPECT_EQ(a.offset[c], b.offset[c]) << "offset " << c;
  }
  ExpectSame(a.steps, b.steps);
}

TEST(KnotCodingTest, MotionRoundTrip) {
  std::mt19937 rng(4);
  for (int trial = 0; trial < 3000; ++trial) {
    const size_t n = (trial % 50 == 0) ? 1024 : rng() % 120;
    const Motion m = RandomMotion(rng, n, trial % 4);
    const auto data = EncodeMotion(m);
    auto back = DecodeMotion(data.data(), data.size(), n);
    ASSERT_TRUE(back.ok()) << back.status().message() << " trial " << trial;
    ExpectSameMotion(m, back.value());
    if (HasFailure()) {
      ADD_FAILURE() << "trial " << trial << " style " << trial % 4 << " knots " << n;
      return;
    }
  }
}

TEST(KnotCodingTest, VersionTwoPacketsHaveNoHistoryFields) {
  // A version 2 stream's packets are read with version 2's syntax: the same
  // motion without the history fields, and bytes a version 2 reader takes.
  std::mt19937 rng(7);
  for (int trial = 0; trial < 500; ++trial) {
    Motion m = RandomMotion(rng, rng() % 80, 1 + trial % 3);
    const auto v2 = EncodeMotion(m, 2);
    auto back = DecodeMotion(v2.data(), v2.size(), m.steps.size(), 2);
    ASSERT_TRUE(back.ok()) << back.status().message();
    m.velocity = m.acceleration = 0;
    m.subspace.clear();
    m.tone = false;
    std::fill(m.gain, m.gain + 3, 0), std::fill(m.offset, m.offset + 3, 0);
    ExpectSameMotion(m, back.value());
    EXPECT_EQ(EncodeMotion(m, 2), v2);
    if (HasFailure()) return;
  }
}

TEST(KnotCodingTest, VersionThreePacketsHaveNoTone) {
  // Version 4 added the tone: a version 3 packet is the same bytes as before it.
  std::mt19937 rng(8);
  for (int trial = 0; trial < 300; ++trial) {
    Motion m = RandomMotion(rng, rng() % 80, 1 + trial % 3);
    m.tone = true;
    m.gain[1] = 3;
    const auto v3 = EncodeMotion(m, 3);
    auto back = DecodeMotion(v3.data(), v3.size(), m.steps.size(), 3);
    ASSERT_TRUE(back.ok()) << back.status().message();
    EXPECT_FALSE(back->tone);
    Motion plain = m;
    plain.tone = false;
    EXPECT_EQ(EncodeMotion(plain, 3), v3);
    EXPECT_EQ(EncodeMotion(plain, 4).size() <= v3.size() + 1, true) << "an absent tone costs under a byte";
    if (HasFailure()) return;
  }
}

TEST(KnotCodingTest, VersionSixTellsTheSpanAgainstThePacketInterval) {
  // Every span round-trips against every packet interval (0: none), with
  // and without a view switch; the span is read the same from the first
  // bits alone; the packet interval's span costs a fraction of a bit.
  std::mt19937 rng(9);
  for (uint32_t nominal = 0; nominal <= kMaxSpan; ++nominal)
    for (uint32_t span = 1; span <= kMaxSpan; ++span) {
      Motion m = RandomMotion(rng, 1 + rng() % 80, span % 4);
      m.span = span;
      const uint32_t shown = rng() % 3;
      m.view_id = rng() % 4;
      const auto data = EncodeMotion(m, 6, shown, nominal);
      auto back = DecodeMotion(data.data(), data.size(), m.steps.size(), 6, shown, false, nominal);
      ASSERT_TRUE(back.ok()) << back.status().message() << " span " << span << " interval " << nominal;
      ExpectSameMotion(m, back.value());
      auto peeked = PeekMotionSpan(data.data(), data.size(), 6, nominal);
      ASSERT_TRUE(peeked.ok());
      EXPECT_EQ(peeked.value(), span);
      if (HasFailure()) return;
    }
  // A talking head's packet: nothing switched, the usual span, history used.
  // Version 5 paid 4.3 bits for not switching and 5 for a span of 4.
  Motion m = RandomMotion(rng, 64, 2);
  m.span = 4;
  m.view_id = 0;
  m.velocity = 2, m.subspace = {5, -3};
  const size_t v5 = EncodeMotion(m, 5, 0).size(), v6 = EncodeMotion(m, 6, 0, 4).size();
  EXPECT_LE(v6 + 1, v5) << "version 6 saves at least a byte: " << v6 << " against " << v5;
  // Read against another interval, a packet says another span or is refused.
  const auto data = EncodeMotion(m, 6, 0, 4);
  auto other = DecodeMotion(data.data(), data.size(), 64, 6, 0, false, 3);
  EXPECT_TRUE(!other.ok() || other->span != 4);
  EXPECT_FALSE(DecodeMotion(data.data(), data.size(), 64, 6, 0, false, kMaxSpan + 1).ok());
}

TEST(KnotCodingTest, SpanOutOfRangeIsClampedOnWrite) {
  // The encoder clamps a span beyond the limit; nothing out of range is written.
  Motion m;
  m.steps.assign(4, IntPoint{1, 0});
  for (uint32_t span : {0u, 1u, 16u, 17u, 1000u}) {
    m.span = span;
    const auto data = EncodeMotion(m);
    auto back = DecodeMotion(data.data(), data.size(), 4);
    ASSERT_TRUE(back.ok()) << "span " << span;
    EXPECT_EQ(back->span, std::clamp<uint32_t>(span, 1, kMaxSpan));
  }
}

TEST(KnotCodingTest, StillFrameCostsAtMostOneByte) {
  // The common case of a packet: nothing moved by a whole step.
  for (uint32_t seq = 0; seq < 16; ++seq) {
    Motion m;
    m.sequence = seq;
    m.steps.assign(48, IntPoint{});
    const auto data = EncodeMotion(m);
    EXPECT_LE(data.size(), 1u) << "sequence " << seq;
    auto back = DecodeMotion(data.data(), data.size(), 48);
    ASSERT_TRUE(back.ok());
    ExpectSameMotion(m, back.value());
  }
}

TEST(KnotCodingTest, MotionGarbageStaysInRange) {
  std::mt19937 rng(5);
  int errors = 0, decoded = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    std::vector<uint8_t> data(rng() % 64);
    for (uint8_t& b : data) b = static_cast<uint8_t>(rng());
    if (trial % 5 == 0) std::fill(data.begin(), data.end(), uint8_t(0xFF));
    const size_t count = rng() % 1025;
    auto r = DecodeMotion(data.data(), data.size(), count);
    if (!r.ok()) {
      EXPECT_EQ(r.status().code(), StatusCode::kCorrupt);
      ++errors;
      continue;
    }
    ++decoded;
    const Motion& m = r.value();
    ASSERT_LT(m.sequence, 1u << kSequenceBits);
    ASSERT_GE(m.span, 1u);
    ASSERT_LE(m.span, kMaxSpan);
    ASSERT_LT(m.view_id, uint32_t(kMaxViews));
    ASSERT_EQ(m.steps.size(), count);
    for (const IntPoint& s : m.steps) {
      ASSERT_LE(std::abs(s.x), kMaxMotionSteps);
      ASSERT_LE(std::abs(s.y), kMaxMotionSteps);
    }
    ASSERT_LE(std::abs(m.global.x), kMaxMotionSteps);
    ASSERT_LE(std::abs(m.global.y), kMaxMotionSteps);
    for (int32_t l : m.linear) ASSERT_LE(std::abs(l), kMaxAffine);
    ASSERT_LE(std::abs(m.velocity), kMaxVelocity);
    ASSERT_LE(std::abs(m.acceleration), kMaxVelocity);
    ASSERT_LE(m.subspace.size(), kMaxSubspace);
    for (int32_t c : m.subspace) ASSERT_LE(std::abs(c), kMaxMotionSteps);
    if (!m.affine) {
      for (int32_t l : m.linear) ASSERT_EQ(l, 0);
    }
  }
  EXPECT_GT(errors, 0);
  EXPECT_GT(decoded, 0);
}

TEST(KnotCodingTest, TruncatedMotionDecodesOrFails) {
  // Every prefix of a real packet: no crash, values in range (the decoder
  // reads zeros past the end, so a prefix may decode to other values).
  std::mt19937 rng(6);
  for (int trial = 0; trial < 200; ++trial) {
    const Motion m = RandomMotion(rng, 60, 1 + trial % 3);
    const auto data = EncodeMotion(m);
    for (size_t cut = 0; cut <= data.size(); ++cut) {
      auto r = DecodeMotion(data.data(), cut, 60);
      if (!r.ok()) continue;
      ASSERT_EQ(r->steps.size(), 60u);
      for (const IntPoint& s : r->steps) ASSERT_LE(std::abs(s.x), kMaxMotionSteps);
      if (cut == data.size()) ExpectSameMotion(m, r.value());
    }
  }
}

TEST(KnotCodingTest, PredictDisplacement) {
  const IntPoint centre{960, 704};
  Motion m;
  EXPECT_EQ(PredictDisplacement(m, {}, 0, {100, 100}, centre, 3).x, 0);
  EXPECT_EQ(PredictDisplacement(m, {}, 0, {100, 100}, centre, 3).y, 0);
  m.global = IntPoint{2, -1};
  EXPECT_EQ(PredictDisplacement(m, {}, 0, {100, 100}, centre, 3).x, 6);
  EXPECT_EQ(PredictDisplacement(m, {}, 0, {100, 100}, centre, 3).y, -3);
  // A small rotation about the centre: the integer prediction follows the
  // real one to within rounding.
  Motion r;
  r.affine = true;
  const double a = 0.01;
  const int32_t c = static_cast<int32_t>(std::lround((std::cos(a) - 1) * 4096)), s = static_cast<int32_t>(std::lround(std::sin(a) * 4096));
  r.linear[0] = c, r.linear[1] = -s, r.linear[2] = s, r.linear[3] = c;
  for (const IntPoint p : {IntPoint{0, 0}, IntPoint{1912, 1400}, IntPoint{500, 1200}, IntPoint{960, 704}}) {
    const double rx = p.x - centre.x, ry = p.y - centre.y;
    const IntPoint d = PredictDisplacement(r, {}, 0, p, centre, 3);
    EXPECT_NEAR(d.x, (r.linear[0] * rx + r.linear[1] * ry) / 4096.0, 1.0);
    EXPECT_NEAR(d.y, (r.linear[2] * rx + r.linear[3] * ry) / 4096.0, 1.0);
  }
}

TEST(KnotCodingTest, HistoryPredictionFollowsItsDefinition) {
  // The history terms against the same prediction in double precision:
  // (velocity L + acceleration (L - B)) / 4 with L and B the last two motions
  // scaled to the span, plus the sum of coefficient x kSubspaceUnit x step x
  // basis / 2^kBasisBits, each rounded once; and CheckReference refuses a
  // reference that lacks what is used.
  std::mt19937 rng(8);
  const IntPoint centre{960, 704};
  for (int trial = 0; trial < 2000; ++trial) {
    const size_t n = 1 + rng() % 40;
    std::vector<IntPoint> last(n), before(n);
    for (IntPoint& p : last) p = IntPoint{int32_t(rng() % 2001) - 1000, int32_t(rng() % 2001) - 1000};
    for (IntPoint& p : before) p = IntPoint{int32_t(rng() % 2001) - 1000, int32_t(rng() % 2001) - 1000};
    MotionReference ref;
    ref.last = &last;
    ref.last_span = 1 + rng() % kMaxSpan;
    ref.before = &before;
    ref.before_span = 1 + rng() % kMaxSpan;
    ref.basis.resize(rng() % (kMaxSubspace + 1));
    for (auto& b : ref.basis) {
      b.resize(2 * n);
      for (int32_t& v : b) v = int32_t(rng() % 8193) - 4096;
    }
    Motion m;
    m.span = 1 + rng() % kMaxSpan;
    m.velocity = int32_t(rng() % (2 * kMaxVelocity + 1)) - kMaxVelocity;
    m.acceleration = trial % 2 ? int32_t(rng() % (2 * kMaxVelocity + 1)) - kMaxVelocity : 0;
    m.subspace.resize(ref.basis.size());
    for (int32_t& c : m.subspace) c = int32_t(rng() % 201) - 100;
    const int step = 1 + rng() % 8;
    ASSERT_TRUE(CheckReference(m, ref, n));
    for (size_t i = 0; i < n; ++i) {
      const IntPoint d = PredictDisplacement(m, ref, i, IntPoint{100, 100}, centre, step);
      const double l = double(m.span) / ref.last_span, b = double(m.span) / ref.before_span;
      const double tx = (m.velocity * last[i].x * l + m.acceleration * (last[i].x * l - before[i].x * b)) / 4.0;
      const double ty = (m.velocity * last[i].y * l + m.acceleration * (last[i].y * l - before[i].y * b)) / 4.0;
      double sx = 0, sy = 0;
      for (size_t k = 0; k < m.subspace.size(); ++k) {
        sx += double(m.subspace[k]) * kSubspaceUnit * step * ref.basis[k][2 * i] / (1 << kBasisBits);
        sy += double(m.subspace[k]) * kSubspaceUnit * step * ref.basis[k][2 * i + 1] / (1 << kBasisBits);
      }
      // Two roundings of at most half a unit each.
      ASSERT_NEAR(d.x, tx + sx, 1.0) << "trial " << trial << " knot " << i;
      ASSERT_NEAR(d.y, ty + sy, 1.0) << "trial " << trial << " knot " << i;
    }
    Motion more = m;
    more.subspace.push_back(1);
    EXPECT_FALSE(CheckReference(more, ref, n));
    EXPECT_EQ(CheckReference(m, ref, n + 1), m.velocity == 0 && m.acceleration == 0 && m.subspace.empty());
    MotionReference none, one = ref;
    one.before = nullptr;
    EXPECT_EQ(CheckReference(m, none, n), m.velocity == 0 && m.acceleration == 0 && m.subspace.empty());
    EXPECT_EQ(CheckReference(m, one, n), m.acceleration == 0) << "the second-order term needs two motions";
  }
}

TEST(MotionHistoryTest, BasisIsOrthonormalAndSpansThePlantedMotions) {
  // Motions that are random mixtures of three directions plus a little
  // noise: the first three basis vectors are unit vectors, orthogonal, and
  // span the three directions; the fourth, if any, is weak noise.
  std::mt19937 rng(9);
  std::normal_distribution<double> gauss;
  const size_t n = 64;
  std::vector<std::vector<double>> planted(3, std::vector<double>(2 * n));
  for (auto& d : planted)
    for (double& v : d) v = gauss(rng) * 20;
  MotionHistory h;
  for (int t = 0; t < 30; ++t) {
    std::vector<IntPoint> m(n);
    const double a = gauss(rng), b = gauss(rng), c = gauss(rng) * 0.5;
    for (size_t i = 0; i < n; ++i)
      m[i] = IntPoint{int32_t(std::lround(a * planted[0][2 * i] + b * planted[1][2 * i] + c * planted[2][2 * i] + gauss(rng) * 0.3)),
                      int32_t(std::lround(a * planted[0][2 * i + 1] + b * planted[1][2 * i + 1] + c * planted[2][2 * i + 1] +
                                          gauss(rng) * 0.3))};
    h.Add(m, 3);
  }
  EXPECT_EQ(h.size(), kMaxMotionHistory) << "the history keeps the latest only";
  const auto basis = h.Basis(4);
  ASSERT_GE(basis.size(), 3u);
  const double one = double(1 << kBasisBits) * (1 << kBasisBits);
  for (size_t a = 0; a < basis.size(); ++a)
    for (size_t b = 0; b < basis.size(); ++b) {
      double dot = 0;
      for (size_t i = 0; i < 2 * n; ++i) dot += double(basis[a][i]) * basis[b][i];
      EXPECT_NEAR(dot / one, a == b ? 1.0 : 0.0, 2e-3) << a << "," << b;
    }
  // Each planted direction lies in the span of the first three.
  for (const auto& d : planted) {
    double norm = 0, in_span = 0;
    for (double v : d) norm += v * v;
    for (size_t k = 0; k < 3; ++k) {
      double dot = 0;
      for (size_t i = 0; i < 2 * n; ++i) dot += d[i] * basis[k][i] / (1 << kBasisBits);
      in_span += dot * dot;
    }
    EXPECT_GT(in_span / norm, 0.999);
  }
  // The same history gives the same integers; another knot count starts afresh.
  EXPECT_EQ(h.Basis(4), basis);
  EXPECT_EQ(h.Basis(2), std::vector<std::vector<int32_t>>(basis.begin(), basis.begin() + 2));
  h.Add(std::vector<IntPoint>(n + 1, IntPoint{3, 4}), 1);
  EXPECT_EQ(h.size(), 1u);
  EXPECT_EQ(h.Basis(4).size(), 1u);
  h.Add(std::vector<IntPoint>(n + 1, IntPoint{6, 8}), 1);
  EXPECT_EQ(h.Basis(4).size(), 1u) << "two parallel motions span one direction";
  h.Clear();
  EXPECT_TRUE(h.Basis(4).empty());
  h.Add(std::vector<IntPoint>(n + 1, IntPoint{}), 1);
  EXPECT_TRUE(h.Basis(4).empty()) << "no motion, no direction";
}

}  // namespace
}  // namespace knotcast
