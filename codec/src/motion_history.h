// Backward-adaptive prediction of knot motion: what both sides learn from the
// motions they have already decoded, so that nothing of it is sent. The
// history holds each knot packet's displacement of the tracked knots; from it
// come the previous motion (a velocity predictor) and the motion subspace, the
// principal directions of the recent motions (a talking head repeats a few
// patterns: the jaw opening, the head nodding).
//
// Encoder and decoder must compute the same integers. The only floating point
// is a cyclic Jacobi eigen-decomposition of the history's Gram matrix (exact
// integers) with IEEE +, -, *, / and sqrt in a fixed order, without fused
// multiply-add (this file is compiled with -ffp-contract=off), and its result
// is rounded to integers before either side uses it.
#ifndef KNOTCAST_CODEC_MOTION_HISTORY_H_
#define KNOTCAST_CODEC_MOTION_HISTORY_H_

#include <cstddef>
#include <cstdint>
#include <deque>
#include <vector>

#include "mesh.h"

namespace knotcast {

constexpr size_t kMaxMotionHistory = 24;  // packets remembered: about 3 s at 8 a second
constexpr size_t kMaxSubspace = 6;        // principal directions a packet may use
constexpr int kBasisBits = 12;            // basis vectors are unit vectors in 1/2^kBasisBits

class MotionHistory {
 public:
  void Clear() { motions_.clear(), spans_.clear(), basis_valid_ = false; }
  // One packet's displacement of every tracked knot (1/8 pixel) over its span
  // of frames. A motion of another knot count clears the history first.
  void Add(const std::vector<IntPoint>& motion, uint32_t span);
  size_t size() const { return motions_.size(); }
  bool empty() const { return motions_.empty(); }
  const std::vector<IntPoint>& last() const { return motions_.back(); }
  uint32_t last_span() const { return spans_.back(); }
  // The motion before the last; size() >= 2.
  const std::vector<IntPoint>& before() const { return motions_[motions_.size() - 2]; }
  uint32_t before_span() const { return spans_[spans_.size() - 2]; }

  // Up to `count` principal directions of the stored motions (uncentred),
  // strongest first, each 2 x knots integers (x, y per knot) of a unit vector
  // in 1/2^kBasisBits; fewer when the motions span fewer dimensions. Each
  // count's basis is a prefix of the next's, so the kMaxSubspace directions
  // are computed once per history (the encoder asks when it makes a packet
  // and again when its own receiver applies it).
  std::vector<std::vector<int32_t>> Basis(size_t count) const;

 private:
  std::vector<std::vector<int32_t>> ComputeBasis(size_t count) const;
  std::deque<std::vector<IntPoint>> motions_;
  std::deque<uint32_t> spans_;
  mutable std::vector<std::vector<int32_t>> basis_;  // Basis(kMaxSubspace) of the history as it is
  mutable bool basis_valid_ = false;
};

}  // namespace knotcast

#endif  // KNOTCAST_CODEC_MOTION_HISTORY_H_
