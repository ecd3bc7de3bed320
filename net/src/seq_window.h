#ifndef KNOTCAST_NET_SRC_SEQ_WINDOW_H_
#define KNOTCAST_NET_SRC_SEQ_WINDOW_H_

#include <bitset>
#include <cstdint>

namespace knotcast::net {

// Which of the last kSize sequence numbers have been seen: a duplicate is
// known as one whatever became of the frame it carried (a copy that comes
// after its frame was shown is still a copy). Numbers older than the window
// count as seen: nothing that old is wanted.
class SeqWindow {
 public:
  static constexpr uint32_t kSize = 1024;

  // True when `seq` was not seen before (and marks it seen).
  bool Accept(uint32_t seq) {
    if (!any_) {
      any_ = true, top_ = seq, seen_.reset(), seen_.set(seq % kSize);
      return true;
    }
    if (seq > top_) {
      const uint64_t ahead = uint64_t(seq) - top_;
      if (ahead >= kSize) {
        seen_.reset();
      } else {
        for (uint32_t q = top_ + 1; q != seq; ++q) seen_.reset(q % kSize);
      }
      top_ = seq;
      seen_.set(seq % kSize);
      return true;
    }
    if (top_ - seq >= kSize || seen_.test(seq % kSize)) return false;
    seen_.set(seq % kSize);
    return true;
  }

 private:
  std::bitset<kSize> seen_;
  uint32_t top_ = 0;
  bool any_ = false;
};

}  // namespace knotcast::net

#endif  // KNOTCAST_NET_SRC_SEQ_WINDOW_H_
