#include "range_coder.h"

#include <algorithm>
#include <cmath>

namespace knotcast {
namespace {
constexpr uint32_t kTop = 1u << 24;
}

BitModel::BitModel(double prob_zero, int rate) : shift(static_cast<uint8_t>(rate)) {
  const double p = std::clamp(prob_zero, 1.0 / 64, 63.0 / 64);
  p0 = static_cast<uint16_t>(std::lround(p * kProbOne));
}

void RangeEncoder::ShiftLow() {
  if (static_cast<uint32_t>(low_) < 0xFF000000u || (low_ >> 32) != 0) {
    const uint8_t carry = static_cast<uint8_t>(low_ >> 32);
    uint8_t temp = cache_;
    do {
      const uint8_t byte = static_cast<uint8_t>(temp + carry);
      if (first_byte_) first_byte_ = false;  // always 0, implied by the decoder
      else out_.push_back(byte);
      temp = 0xFF;
    } while (--cache_size_ != 0);
    cache_ = static_cast<uint8_t>(low_ >> 24);
  }
  ++cache_size_;
  low_ = (low_ & 0x00FFFFFFu) << 8;
}

void RangeEncoder::EncodeBit(BitModel& m, int bit) {
  const uint32_t bound = (range_ >> kProbBits) * m.p0;
  if (bit) {
    low_ += bound;
    range_ -= bound;
  } else {
    range_ = bound;
  }
  m.Update(bit);
  while (range_ < kTop) {
    range_ <<= 8;
    ShiftLow();
  }
}

void RangeEncoder::EncodeRaw(uint32_t value, int count) {
  for (int i = count - 1; i >= 0; --i) {
    range_ >>= 1;
    if ((value >> i) & 1) low_ += range_;
    while (range_ < kTop) {
      range_ <<= 8;
      ShiftLow();
    }
  }
}

void RangeEncoder::EncodeGolomb(BitModel* models, uint32_t value) { EncodeGolombWith(*this, models, value); }

std::vector<uint8_t> RangeEncoder::Finish() {
  // Any value in [low, low + range) decodes the same; take the one with the
  // most trailing zeros so the fewest bytes need be written.
  const uint64_t hi = low_ + range_;  // exclusive
  for (int k = 32; k >= 0; --k) {
    const uint64_t mask = (uint64_t{1} << k) - 1;
    const uint64_t v = (low_ + mask) & ~mask;
    if (v < hi) {
      low_ = v;
      break;
    }
  }
  for (int i = 0; i < 5; ++i) ShiftLow();
  while (!out_.empty() && out_.back() == 0) out_.pop_back();
  return std::move(out_);
}

RangeDecoder::RangeDecoder(const uint8_t* data, size_t size) : data_(data), size_(size) {
  for (int i = 0; i < 4; ++i) code_ = (code_ << 8) | NextByte();
}

uint8_t RangeDecoder::NextByte() {
  if (pos_ < size_) return data_[pos_++];
  ++overrun_;
  return 0;
}

int RangeDecoder::DecodeBit(BitModel& m) {
  const uint32_t bound = (range_ >> kProbBits) * m.p0;
  int bit;
  if (code_ < bound) {
    range_ = bound;
    bit = 0;
  } else {
    code_ -= bound;
    range_ -= bound;
    bit = 1;
  }
  m.Update(bit);
  while (range_ < kTop) {
    range_ <<= 8;
    code_ = (code_ << 8) | NextByte();
  }
  return bit;
}

uint32_t RangeDecoder::DecodeRaw(int count) {
  uint32_t v = 0;
  for (int i = 0; i < count; ++i) {
    range_ >>= 1;
    int bit = 0;
    if (code_ >= range_) {
      code_ -= range_;
      bit = 1;
    }
    v = (v << 1) | bit;
    while (range_ < kTop) {
      range_ <<= 8;
      code_ = (code_ << 8) | NextByte();
    }
  }
  return v;
}

bool RangeDecoder::DecodeGolomb(BitModel* models, uint32_t* value) {
  int k = 0;
  while (DecodeBit(models[std::min(k, kGolombClasses - 1)])) {
    if (++k > 31) return false;
  }
  uint64_t v = 1;
  for (int i = k - 1; i >= 0; --i) {
    const int bit = (i == k - 1) ? DecodeBit(models[kGolombClasses + std::min(k, kGolombClasses - 1)])
                                 : static_cast<int>(DecodeRaw(1));
    v = (v << 1) | static_cast<uint64_t>(bit);
  }
  if (v - 1 > 0xFFFFFFFFu) return false;
  *value = static_cast<uint32_t>(v - 1);
  return true;
}

}  // namespace knotcast
