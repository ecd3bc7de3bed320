// The live path of the knotcast program: a clip encoded at its frame rate and
// sent over UDP (knotcast send, the demo's sender), and a receiver writing
// what it rebuilds to a video file (knotcast recv, the demo's receiver).
#ifndef KNOTCAST_DEMO_STREAMING_H_
#define KNOTCAST_DEMO_STREAMING_H_

#include <atomic>
#include <string>

#include "avatar.h"
#include "knotcast/net.h"
#include "pipeline.h"

namespace knotcast::demo {

struct SendResult {
  EncodeStats encode;
  net::SenderStats net;
  double wire_kbps = 0;  // UDP/IP headers included
};
// Encodes `input` in real time and streams it to host:port. `kc`, when not
// empty, also gets the stream as a .kc file.
Result<SendResult> SendFile(const std::string& input, const net::SenderConfig& config, const EncodeOptions& options,
                            const std::string& kc = "");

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
