// Adaptive binary range coder (the LZMA construction: 32-bit range, carry
// propagated through a cached byte) with a short flush: the final value is
// chosen with the most trailing zero bits and trailing zero bytes are dropped,
// because the decoder reads zeros past the end. An empty message is 0 bytes.
#ifndef KNOTCAST_CODEC_RANGE_CODER_H_
#define KNOTCAST_CODEC_RANGE_CODER_H_

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace knotcast {

constexpr int kProbBits = 12;
constexpr uint32_t kProbOne = 1u << kProbBits;

// Probability that the next bit is 0, in 1/4096, adapted after every bit.
struct BitModel {
  uint16_t p0 = kProbOne / 2;
  uint8_t shift = 4;  // adaptation rate: larger is slower
  BitModel() = default;
  explicit BitModel(double prob_zero, int rate = 4);
  void Update(int bit) {
    if (bit) p0 -= p0 >> shift;
    else p0 += (kProbOne - p0) >> shift;
  }
};

class RangeEncoder {
 public:
  void EncodeBit(BitModel& m, int bit);
  // Equiprobable bits, most significant first; count <= 24.
  void EncodeRaw(uint32_t value, int count);
  // Exp-Golomb order 0 of value with adaptive models for the prefix and the
  // suffix bits of each magnitude class; models must hold kGolombModels.
  void EncodeGolomb(BitModel* models, uint32_t value);
  std::vector<uint8_t> Finish();

 private:
  void ShiftLow();
  uint64_t low_ = 0;
  uint32_t range_ = 0xFFFFFFFFu;
  uint8_t cache_ = 0;
  uint64_t cache_size_ = 1;
  bool first_byte_ = true;  // the first byte of an LZMA-style stream is always 0: not stored
  std::vector<uint8_t> out_;
};

class RangeDecoder {
 public:
  RangeDecoder(const uint8_t* data, size_t size);
  int DecodeBit(BitModel& m);
  uint32_t DecodeRaw(int count);
  // Returns false when the code is longer than any value the encoder can emit.
  bool DecodeGolomb(BitModel* models, uint32_t* value);
  // Bytes read beyond the end of the data. Trailing zero bytes are never
  // stored, so a valid message may read past its end; callers range-check
  // what they decode instead.
  size_t overrun() const { return overrun_; }

 private:
  uint8_t NextByte();
  const uint8_t* data_;
  size_t size_;
  size_t pos_ = 0;
  size_t overrun_ = 0;
  uint32_t range_ = 0xFFFFFFFFu;
  uint32_t code_ = 0;
};

// Models used by one Exp-Golomb coded quantity: 20 prefix + 20 suffix slots.
constexpr int kGolombClasses = 20;
constexpr int kGolombModels = 2 * kGolombClasses;

// The Exp-Golomb code as bits: value + 1 = 1xxxx (k suffix bits) is k ones
// and a zero, each modelled by its class, then the suffix, the top bit
// modelled per class and the rest near uniform. Any coder with EncodeBit
// and EncodeRaw: RangeEncoder, and its tests' reference model.
template <typename Coder>
void EncodeGolombWith(Coder& coder, BitModel* models, uint32_t value) {
  const uint64_t v = static_cast<uint64_t>(value) + 1;
  int k = 0;
  while ((v >> (k + 1)) != 0) ++k;
  for (int i = 0; i < k; ++i) coder.EncodeBit(models[std::min(i, kGolombClasses - 1)], 1);
  coder.EncodeBit(models[std::min(k, kGolombClasses - 1)], 0);
  for (int i = k - 1; i >= 0; --i) {
    if (i == k - 1) coder.EncodeBit(models[kGolombClasses + std::min(k, kGolombClasses - 1)], (v >> i) & 1);
    else coder.EncodeRaw((v >> i) & 1, 1);
  }
}

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_RANGE_CODER_H_
