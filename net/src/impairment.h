// The sender's built-in network impairment: which datagrams are lost and
// when the others leave (delay, jitter, reordering, duplicates, a
// bottleneck rate), seeded.
#ifndef KNOTCAST_NET_IMPAIRMENT_H_
#define KNOTCAST_NET_IMPAIRMENT_H_

#include <cstdint>
#include <random>
#include <vector>

#include "knotcast/net.h"

namespace knotcast::net {

class ImpairedLink {
 public:
  explicit ImpairedLink(const Impairment& impairment) : imp_(impairment), rng_(impairment.seed) {}
  // When (monotonic microseconds) copies of a datagram of `bytes` handed
  // over at `now_us` leave: none when it is lost, two when duplicated.
  std::vector<uint64_t> Schedule(size_t bytes, uint64_t now_us);
  uint64_t lost() const { return lost_; }
  // Whether to change a byte of the next copy sent, and which (of `bytes`).
  bool Tamper(size_t bytes, size_t* at) {
    if (imp_.tamper <= 0 || bytes == 0 || Uniform() >= imp_.tamper) return false;
    *at = std::uniform_int_distribution<size_t>(0, bytes - 1)(rng_);
    return true;
  }

 private:
  double Uniform() { return std::uniform_real_distribution<double>(0.0, 1.0)(rng_); }
  Impairment imp_;
  std::mt19937_64 rng_;
  bool bad_ = false;        // Gilbert model: in a run of losses
  uint64_t link_free_us_ = 0;  // the bottleneck is busy until then
  uint64_t lost_ = 0;
};

}  // namespace knotcast::net

#endif  // KNOTCAST_NET_IMPAIRMENT_H_
