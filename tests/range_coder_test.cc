// The adaptive binary range coder: round trips of random and adversarial
// streams, its bytes against a slow reference model of the same coder (one
// unbounded integer instead of the cache-and-carry register), and its size
// against the ideal code length -sum log2 p computed here with the same
// adaptive models (an arithmetic coder can only lose a little to rounding
// and to its flush).
#include "range_coder.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

namespace knotcast {
namespace {

// One coded symbol of a test message.
struct Op {
  enum Kind { kBit, kRaw, kGolomb } kind;
  int model;       // model index for kBit, model-set index for kGolomb
  uint32_t value;  // the bit, the raw value or the Golomb value
  int count;       // raw bit count
};

struct Message {
  std::vector<Op> ops;
  std::vector<BitModel> models;                 // initial states of the bit models
  std::vector<std::vector<BitModel>> golomb;    // initial states of the Golomb model sets
};

// `msg` through a coder with RangeEncoder's interface.
template <typename Coder = RangeEncoder>
std::vector<uint8_t> Encode(const Message& msg) {
  std::vector<BitModel> models = msg.models;
  std::vector<std::vector<BitModel>> golomb = msg.golomb;
  Coder enc;
  for (const Op& op : msg.ops) {
    switch (op.kind) {
      case Op::kBit: enc.EncodeBit(models[op.model], static_cast<int>(op.value)); break;
      case Op::kRaw: enc.EncodeRaw(op.value, op.count); break;
      case Op::kGolomb: enc.EncodeGolomb(golomb[op.model].data(), op.value); break;
    }
  }
  return enc.Finish();
}

// Decodes `msg`'s sequence of symbols from `data` and checks every one.
void ExpectDecodes(const Message& msg, const std::vector<uint8_t>& data) {
  std::vector<BitModel> models = msg.models;
  std::vector<std::vector<BitModel>> golomb = msg.golomb;
  RangeDecoder dec(data.data(), data.size());
  for (size_t i = 0; i < msg.ops.size(); ++i) {
    const Op& op = msg.ops[i];
    switch (op.kind) {
      case Op::kBit:
        ASSERT_EQ(static_cast<uint32_t>(dec.DecodeBit(models[op.model])), op.value) << "symbol " << i << " (bit)";
        break;
      case Op::kRaw:
        ASSERT_EQ(dec.DecodeRaw(op.count), op.value) << "symbol " << i << " (raw, " << op.count << " bits)";
        break;
      case Op::kGolomb: {
        uint32_t v = 0;
        ASSERT_TRUE(dec.DecodeGolomb(golomb[op.model].data(), &v)) << "symbol " << i << " (golomb)";
        ASSERT_EQ(v, op.value) << "symbol " << i << " (golomb)";
        break;
      }
    }
  }
}

// The ideal adaptive code length in bits: each modelled bit costs
// -log2 of the probability its model gave it, each raw bit one bit.
// Only for messages without Golomb symbols.
double IdealBits(const Message& msg) {
  std::vector<BitModel> models = msg.models;
  double bits = 0;
  for (const Op& op : msg.ops) {
    if (op.kind == Op::kRaw) {
      bits += op.count;
    } else if (op.kind == Op::kBit) {
      BitModel& m = models[op.model];
      const double p0 = double(m.p0) / kProbOne;
      bits += -std::log2(op.value ? 1.0 - p0 : p0);
      m.Update(static_cast<int>(op.value));
    }
  }
  return bits;
}

// Encodes, decodes and checks the size against the ideal length: rounding
// of the range costs at most ~2^-12 relative per symbol (< 0.0004 bit), the
// flush at most 5 bytes. A short flush and dropped trailing zeros can make a
// message shorter than its ideal length, so the lower bound is only used
// where asked for (messages whose end is not mostly zeros).
void RoundTrip(const Message& msg, bool check_lower_bound = false) {
  const std::vector<uint8_t> data = Encode(msg);
  ExpectDecodes(msg, data);
  bool has_golomb = false;
  for (const Op& op : msg.ops) has_golomb |= op.kind == Op::kGolomb;
  if (has_golomb) return;
  const double ideal_bytes = IdealBits(msg) / 8;
  const double slack = 6 + msg.ops.size() * 0.0004 / 8;
  EXPECT_LE(double(data.size()), ideal_bytes + slack) << "ideal " << ideal_bytes << " bytes for " << msg.ops.size()
                                                       << " symbols";
  if (check_lower_bound) {
    EXPECT_GE(double(data.size()), ideal_bytes - 5) << "ideal " << ideal_bytes << " bytes";
  }
}

Message BitsOnOneModel(const std::vector<int>& bits, BitModel model = BitModel()) {
  Message msg;
  msg.models = {model};
  for (int b : bits) msg.ops.push_back({Op::kBit, 0, uint32_t(b), 0});
  return msg;
}

TEST(RangeCoderTest, EmptyMessageIsZeroBytes) {
  RangeEncoder enc;
  EXPECT_TRUE(enc.Finish().empty());
  // Decoding past the end reads zeros and reports the overrun.
  RangeDecoder dec(nullptr, 0);
  BitModel m;
  EXPECT_EQ(dec.DecodeBit(m), 0);
  EXPECT_GT(dec.overrun(), 0u);
}

TEST(RangeCoderTest, SingleBits) {
  for (int b = 0; b < 2; ++b)
    for (int rate = 1; rate <= 7; ++rate)
      for (double p : {1.0 / 64, 0.3, 0.5, 0.9, 63.0 / 64}) {
        RoundTrip(BitsOnOneModel({b}, BitModel(p, rate)));
        if (HasFatalFailure()) return;
      }
}

TEST(RangeCoderTest, LongRunsOfZerosOnesAndAlternating) {
  const int n = 200000;  // > 1e5 bits each
  for (int rate : {1, 4, 7}) {
    RoundTrip(BitsOnOneModel(std::vector<int>(n, 0), BitModel(0.5, rate)));
    RoundTrip(BitsOnOneModel(std::vector<int>(n, 1), BitModel(0.5, rate)));
    std::vector<int> alt(n);
    for (int i = 0; i < n; ++i) alt[i] = i & 1;
    RoundTrip(BitsOnOneModel(alt, BitModel(0.5, rate)), true);
    if (HasFatalFailure()) return;
  }
}

TEST(RangeCoderTest, AllZerosCostAlmostNothing) {
  // A run of the likely bit on a fast model: the ideal cost is a few bits,
  // and zeros at the end of a message are not even stored.
  const auto data = Encode(BitsOnOneModel(std::vector<int>(150000, 0), BitModel(0.5, 4)));
  EXPECT_LE(data.size(), 8u);
}

TEST(RangeCoderTest, ExtremeProbabilities) {
  // Rate-1 models swing to p0 = 1/4096 and 4095/4096 after a few bits; the
  // unlikely bit then costs 12 bits and must still decode.
  std::mt19937 rng(1);
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<int> bits;
    for (int run = 0; run < 400; ++run) {
      const int likely = rng() & 1;
      const int len = 1 + rng() % 300;
      for (int i = 0; i < len; ++i) bits.push_back(likely);
      bits.push_back(!likely);
    }
    RoundTrip(BitsOnOneModel(bits, BitModel(0.5, 1)));
    if (HasFatalFailure()) return;
    // The model really reached the extremes.
    BitModel m(0.5, 1);
    for (int i = 0; i < 40; ++i) m.Update(0);
    EXPECT_EQ(m.p0, kProbOne - 1);
    for (int i = 0; i < 40; ++i) m.Update(1);
    EXPECT_EQ(m.p0, 1);
  }
}

TEST(RangeCoderTest, HighlySkewedRandomBits) {
  std::mt19937 rng(2);
  for (double p1 : {0.0005, 0.01, 0.2, 0.8, 0.99, 0.9995}) {
    for (int rate : {2, 4, 6}) {
      std::bernoulli_distribution d(p1);
      std::vector<int> bits(120000);
      for (int& b : bits) b = d(rng);
      RoundTrip(BitsOnOneModel(bits, BitModel(0.5, rate)), p1 > 0.05 && p1 < 0.95);
      if (HasFatalFailure()) return;
    }
  }
}

TEST(RangeCoderTest, RawBits) {
  std::mt19937 rng(3);
  Message msg;
  for (int i = 0; i < 30000; ++i) {
    const int count = 1 + static_cast<int>(rng() % 24);
    const uint32_t value = rng() & ((1u << count) - 1);
    msg.ops.push_back({Op::kRaw, 0, value, count});
  }
  RoundTrip(msg, true);
  // All-ones raw values keep the low end of the range at ...FFFF, the worst
  // case for carry propagation; then a carry must ripple through.
  Message ones;
  ones.models = {BitModel(0.5, 4)};
  for (int i = 0; i < 5000; ++i) ones.ops.push_back({Op::kRaw, 0, (1u << 24) - 1, 24});
  for (int i = 0; i < 50; ++i) ones.ops.push_back({Op::kBit, 0, 1, 0});
  for (int i = 0; i < 5000; ++i) ones.ops.push_back({Op::kRaw, 0, (1u << 23) - 1, 23});
  RoundTrip(ones);
}

TEST(RangeCoderTest, GolombValues) {
  Message msg;
  msg.golomb.assign(2, std::vector<BitModel>(kGolombModels));
  std::vector<uint32_t> values = {0, 1, 2, 3, 4, 7, 8, 255, 256, 65535, 65536, 0x7FFFFFFFu, 0x80000000u,
                                  0xFFFFFFFDu, 0xFFFFFFFEu};  // 2^32 - 2 is the largest codable value
  for (int k = 0; k < 32; ++k) {
    values.push_back((1u << k) - 1);
    values.push_back(1u << k);
    if (k) values.push_back((1u << k) + 1);
  }
  std::mt19937 rng(4);
  for (int i = 0; i < 3000; ++i) values.push_back(rng() >> (rng() % 32));
  for (uint32_t& v : values)
    if (v == 0xFFFFFFFFu) v = 0xFFFFFFFEu;
  size_t bound_bits = 0;
  for (size_t i = 0; i < values.size(); ++i) {
    msg.ops.push_back({Op::kGolomb, int(i % 2), values[i], 0});
    const uint64_t v = uint64_t(values[i]) + 1;
    int k = 0;
    while ((v >> (k + 1)) != 0) ++k;
    bound_bits += 2 * k + 1;  // Exp-Golomb length; adaptive models may only do better, up to rounding
  }
  const auto data = Encode(msg);
  ExpectDecodes(msg, data);
  EXPECT_LE(data.size(), bound_bits / 8 + 16 + values.size() / 8) << "Exp-Golomb bound " << bound_bits / 8 << " bytes";
}

TEST(RangeCoderTest, GolombRejectsOverlongCode) {
  // A stream of 0xFF decodes as ones forever: no value the encoder can emit.
  const std::vector<uint8_t> ff(64, 0xFF);
  RangeDecoder dec(ff.data(), ff.size());
  BitModel models[kGolombModels];
  uint32_t v = 12345;
  EXPECT_FALSE(dec.DecodeGolomb(models, &v));
}

TEST(RangeCoderTest, RandomMixedMessages) {
  std::mt19937 rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    Message msg;
    const int n_models = 1 + rng() % 8;
    for (int i = 0; i < n_models; ++i)
      msg.models.push_back(BitModel(std::uniform_real_distribution<double>(0, 1)(rng), 1 + rng() % 7));
    msg.golomb.assign(1 + rng() % 3, std::vector<BitModel>(kGolombModels, BitModel(0.7)));
    const bool with_golomb = trial % 2;
    const int n = (trial % 10 == 0) ? 20000 : static_cast<int>(rng() % 400);
    std::vector<double> bias(n_models);
    for (double& b : bias) b = std::uniform_real_distribution<double>(0, 1)(rng);
    for (int i = 0; i < n; ++i) {
      const int kind = rng() % (with_golomb ? 3 : 2);
      if (kind == 0) {
        const int m = rng() % n_models;
        msg.ops.push_back({Op::kBit, m, uint32_t(std::bernoulli_distribution(bias[m])(rng)), 0});
      } else if (kind == 1) {
        const int count = 1 + rng() % 24;
        msg.ops.push_back({Op::kRaw, 0, static_cast<uint32_t>(rng() & ((1u << count) - 1)), count});
      } else {
        uint32_t v = rng() >> (rng() % 32);
        if (v == 0xFFFFFFFFu) v--;
        msg.ops.push_back({Op::kGolomb, int(rng() % msg.golomb.size()), v, 0});
      }
    }
    RoundTrip(msg);
    if (HasFatalFailure()) {
      ADD_FAILURE() << "trial " << trial;
      return;
    }
  }
}

// The same coder written the obvious way: the code value is one unbounded
// integer (little-endian bytes), renormalisation multiplies it by 256, and
// the output is its bytes at the end. No cache, no carry tricks, no 64-bit
// window: if the fast encoder's bookkeeping were wrong anywhere (a carry
// through a run of 0xFF bytes, the short flush), the bytes would differ.
class ReferenceEncoder {
 public:
  void EncodeBit(BitModel& m, int bit) {
    const uint32_t bound = (range_ >> kProbBits) * m.p0;
    if (bit) {
      Add(bound);
      range_ -= bound;
    } else {
      range_ = bound;
    }
    m.Update(bit);
    Normalise();
  }
  void EncodeRaw(uint32_t value, int count) {
    for (int i = count - 1; i >= 0; --i) {
      range_ >>= 1;
      if ((value >> i) & 1) Add(range_);
      Normalise();
    }
  }
  void EncodeGolomb(BitModel* models, uint32_t value) { EncodeGolombWith(*this, models, value); }
  // The value in [low, low + range) with the most trailing zero bits (up to
  // 32), as shifts + 4 big-endian bytes, without its trailing zero bytes.
  std::vector<uint8_t> Finish() {
    for (int k = 32; k >= 0; --k) {
      const uint64_t mod = k == 0 ? 0 : LowBits() & ((uint64_t{1} << k) - 1);
      const uint64_t delta = mod == 0 ? 0 : (uint64_t{1} << k) - mod;
      if (delta < range_) {
        Add(delta);
        break;
      }
    }
    std::vector<uint8_t> out(shifts_ + 4, 0);
    EXPECT_LE(low_.size(), out.size() + 0) << "the code value outgrew its bytes";
    for (size_t i = 0; i < low_.size() && i < out.size(); ++i) out[out.size() - 1 - i] = low_[i];
    while (!out.empty() && out.back() == 0) out.pop_back();
    return out;
  }

 private:
  void Add(uint64_t v) {
    for (size_t i = 0; v != 0 || i < 1; ++i) {
      if (i == low_.size()) low_.push_back(0);
      const uint64_t sum = uint64_t(low_[i]) + (v & 0xFF);
      low_[i] = static_cast<uint8_t>(sum);
      v = (v >> 8) + (sum >> 8);
    }
  }
  void Normalise() {
    while (range_ < (1u << 24)) {
      range_ <<= 8;
      low_.insert(low_.begin(), 0);
      ++shifts_;
    }
  }
  uint64_t LowBits() const {  // the low 40 bits of the code value
    uint64_t v = 0;
    for (size_t i = 0; i < 5 && i < low_.size(); ++i) v |= uint64_t(low_[i]) << (8 * i);
    return v;
  }
  std::vector<uint8_t> low_;  // little-endian
  uint32_t range_ = 0xFFFFFFFFu;
  size_t shifts_ = 0;
};

TEST(RangeCoderTest, SameBytesAsTheReferenceModel) {
  std::mt19937 rng(11);
  int carries = 0;
  for (int trial = 0; trial < 300; ++trial) {
    Message msg;
    const int n_models = 1 + rng() % 6;
    for (int i = 0; i < n_models; ++i)
      msg.models.push_back(BitModel(std::uniform_real_distribution<double>(0, 1)(rng), 1 + rng() % 7));
    msg.golomb.assign(2, std::vector<BitModel>(kGolombModels, BitModel(0.7)));
    // Adversarial mixes: biased bits that drive the models to their extreme
    // probabilities, runs of ones (carries through 0xFF bytes), raw bits.
    const int style = trial % 4;
    const int n = style == 0 ? 3000 : static_cast<int>(rng() % 600);
    for (int i = 0; i < n; ++i) {
      const int kind = style == 3 ? int(rng() % 3) : int(rng() % 5 == 0);
      if (kind == 0) {
        const int m = rng() % n_models;
        const double p1 = style == 1 ? 0.999 : style == 2 ? 0.001 : 0.5;
        msg.ops.push_back({Op::kBit, m, uint32_t(std::bernoulli_distribution(p1)(rng)), 0});
      } else if (kind == 1) {
        const int count = 1 + rng() % 24;
        const uint32_t all = (1u << count) - 1;
        msg.ops.push_back({Op::kRaw, 0, style == 1 ? all : uint32_t(rng() & all), count});
      } else {
        const uint32_t v = static_cast<uint32_t>(rng() >> (rng() % 32));
        msg.ops.push_back({Op::kGolomb, int(rng() % 2), v == 0xFFFFFFFFu ? v - 1 : v, 0});
      }
    }
    const std::vector<uint8_t> fast = Encode(msg), slow = Encode<ReferenceEncoder>(msg);
    ASSERT_EQ(fast, slow) << "trial " << trial << " (" << msg.ops.size() << " symbols)";
    carries += std::count(fast.begin(), fast.end(), 0xFF) > 2;
    ExpectDecodes(msg, fast);
    if (HasFatalFailure()) return;
  }
  EXPECT_GT(carries, 10) << "the trials should include runs of 0xFF bytes";
}

TEST(RangeCoderTest, TruncatedMessageNeverReadsOutOfBounds) {
  // The decoder reads zeros past the end; it must count them, not read memory.
  std::mt19937 rng(6);
  Message msg;
  msg.models = {BitModel(0.5, 4)};
  for (int i = 0; i < 2000; ++i) msg.ops.push_back({Op::kBit, 0, uint32_t(rng() & 1), 0});
  const auto data = Encode(msg);
  ASSERT_GT(data.size(), 100u);
  for (size_t cut = 0; cut < data.size(); cut += 7) {
    const std::vector<uint8_t> head(data.begin(), data.begin() + cut);
    RangeDecoder dec(head.data(), head.size());
    BitModel m(0.5, 4);
    for (int i = 0; i < 2000; ++i) (void)dec.DecodeBit(m);
    EXPECT_GT(dec.overrun(), 0u) << "cut at " << cut;
  }
}

}  // namespace
}  // namespace knotcast
