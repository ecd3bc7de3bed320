// The live path of the knotcast program: a clip encoded at its frame rate and
// sent over UDP (knotcast send, the demo's sender), and a receiver writing
// what it rebuilds to a video file (knotcast recv, the demo's receiver).
#ifndef KNOTCAST_DEMO_STREAMING_H_
#define KNOTCAST_DEMO_STREAMING_H_

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "avatar.h"
#include "knotcast/net.h"
#include "pipeline.h"

namespace knotcast::demo {

// A link that carries less than the stream (UDP/IP headers included: the 8
// kbit/s stream is about 13 on the wire) holds its datagrams in a queue that
// grows without end: every frame comes later than the one before. The
// receiver says how many frames it has put out; the frames sent beyond that,
// less what the knot spans, the bundling and the reports hold back anyway,
// are the link's backlog. Once it has been over kBehindS for kBehindForS,
// the target falls, at most every kDownEveryS (the queue needs time to
// drain), by a quarter or to 0.8 of the codec bytes the link delivered over
// the last seconds, whichever is lower; after kUpAfterS without falling
// behind it rises by a tenth, up to the target asked for. Not below an
// eighth of that target, nor 1 kbit/s.
class RateFollower {
 public:
  using Clock = std::chrono::steady_clock;
  RateFollower(double target_kbps, double fps, double held_s)
      : asked_(target_kbps), now_kbps_(target_kbps), fps_(fps), held_s_(held_s) {}
  // A frame's records went to the sender: `bytes` of codec payload.
  void Sent(size_t bytes) {
    total_sent_ += bytes;
    sent_bytes_.push_back(total_sent_);
  }
  std::optional<double> Update(uint32_t frames_sent, uint32_t frames_out, Clock::time_point now) {
    if (frames_out == 0 || !(asked_ > 0)) return std::nullopt;  // nothing heard yet, or fixed quality
    if (!started_) started_ = true, last_change_ = last_behind_ = now;
    // What the link delivered: the payload of the frames the receiver put out.
    // (Only the frames not yet out are kept, and the last one that is.)
    while (sent_first_ + 1 < frames_out && !sent_bytes_.empty()) sent_bytes_.pop_front(), ++sent_first_;
    const size_t k = frames_out - 1 - std::min<size_t>(sent_first_, frames_out - 1);
    const double delivered = frames_out - 1 >= sent_first_ && k < sent_bytes_.size() ? double(sent_bytes_[k]) : 0;
    if (delivered_.empty() || delivered > delivered_.back().second) delivered_.emplace_back(now, delivered);
    while (delivered_.size() > 2 && std::chrono::duration<double>(now - delivered_[1].first).count() > kRateWindowS)
      delivered_.pop_front();
    const double behind_s = (double(frames_sent) - double(frames_out)) / fps_ - held_s_;
    const double since_change = std::chrono::duration<double>(now - last_change_).count();
    if (behind_s > kBehindS) {
      last_behind_ = now;
      // Behind for a while, not a moment: a burst of loss holds the frames
      // up while they are repaired, then they all come (30 % loss in bursts
      // of 5 made it fall for nothing).
      if (!behind_since_) behind_since_ = now;
      if (std::chrono::duration<double>(now - *behind_since_).count() < kBehindForS) return std::nullopt;
      const double floor = std::max(1.0, asked_ / 8);
      if (since_change < kDownEveryS || now_kbps_ <= floor) return std::nullopt;
      double next = 0.75 * now_kbps_;
      const double span = std::chrono::duration<double>(delivered_.back().first - delivered_.front().first).count();
      if (span >= 1.0) next = std::min(next, 0.8 * 8 * (delivered_.back().second - delivered_.front().second) / span / 1000);
      now_kbps_ = std::max(floor, next);
    } else {
      behind_since_.reset();
      const double calm = std::chrono::duration<double>(now - last_behind_).count();
      if (behind_s > kBehindS / 3 || now_kbps_ >= asked_ || since_change < kUpAfterS || calm < kUpAfterS)
        return std::nullopt;
      now_kbps_ = std::min(asked_, 1.1 * now_kbps_);
    }
    last_change_ = now;
    lowest_ = std::min(lowest_, now_kbps_);
    ++changes_;
    return now_kbps_;
  }
  double lowest() const { return std::min(lowest_, asked_); }
  uint32_t changes() const { return changes_; }

 private:
  static constexpr double kBehindS = 1.0, kBehindForS = 1.5, kDownEveryS = 1.5, kUpAfterS = 3.0, kRateWindowS = 3.0;
  std::optional<Clock::time_point> behind_since_;  // behind more than kBehindS since
  std::deque<uint64_t> sent_bytes_;  // per frame sent from sent_first_ on: the payload up to it
  uint64_t total_sent_ = 0;
  uint32_t sent_first_ = 0;
  std::deque<std::pair<Clock::time_point, double>> delivered_;  // when, and the payload delivered by then
  double asked_, now_kbps_, fps_, held_s_;
  double lowest_ = 1e9;
  uint32_t changes_ = 0;
  bool started_ = false;
  Clock::time_point last_change_{}, last_behind_{};
};


struct SendResult {
  EncodeStats encode;
  net::SenderStats net;
  double wire_kbps = 0;  // UDP/IP headers included
  double lowest_kbps = 0;  // the lowest rate target the link's backlog moved the encoder to (the target when never)
  uint32_t rate_changes = 0;
};
// Encodes `input` in real time and streams it to host:port. `kc`, when not
// empty, also gets the stream as a .kc file. With `follow_link` (and a rate
// target), the target falls while the receiver falls behind (RateFollower).
Result<SendResult> SendFile(const std::string& input, const net::SenderConfig& config, const EncodeOptions& options,
                            const std::string& kc = "", bool follow_link = true);

struct ReceiveResult {
  net::ReceiverStats net;
  StreamInfo stream;
};
// Receives one stream on `config.port` (or the port `ready` is told of,
// when 0) and writes every frame to `output` (y4m, avi, mp4); with `show`
// also in a window when a display exists. With `avatar`, what is written and
// shown is the avatar driven by the stream's knots, not the stream's pictures.
Result<ReceiveResult> ReceiveToFile(const net::ReceiverConfig& config, const std::string& output, bool show,
                                    std::atomic<int>* ready = nullptr, const std::atomic<bool>* stop = nullptr,
                                    AvatarDriver* avatar = nullptr);

// The share of frames of `a` and `b` (two videos of one size) that are equal
// pixel for pixel, and the longest run of unequal frames, in frames.
struct Agreement {
  size_t frames = 0, equal = 0, longest_unequal_run = 0;
  std::vector<size_t> unequal_runs;
  std::vector<uint8_t> same;  // per frame
};
// For each run of frames unequal to the file decode: frames from the last
// frame whose datagram was lost at or before the run's end to the first
// equal frame after it (how long the picture stays wrong once the loss is
// over). The largest, in frames; 0 when no run.
size_t LongestRecovery(const Agreement& agreement, const std::vector<uint32_t>& lost_frames);
Result<Agreement> CompareVideos(const std::string& a, const std::string& b);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_STREAMING_H_
