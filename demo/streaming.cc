#include "streaming.h"

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <mutex>
#include <optional>
#include <thread>
#include <utility>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/highgui.hpp>

#include "video_io.h"

namespace knotcast::demo {

// Two threads, as a calling app would have them: the encoder reads each
// frame at its time on a worker thread, and this thread serves the socket all
// the while. A refresh or a keyframe can take the encoder 100 ms and more (a
// few AV1 encodes); on one thread the datagrams due meanwhile (retransmissions
// after NACKs, or the impaired link's held-back ones) waited for it, and a
// receiver on a short round trip had given them up by then.
Result<SendResult> SendFile(const std::string& input, const net::SenderConfig& config, const EncodeOptions& options,
                            const std::string& kc, bool follow_link) {
  using Clock = std::chrono::steady_clock;
  struct Batch {  // one frame's records, owned: the encoder's are gone once it goes on
    StreamInfo info;
    std::vector<std::vector<uint8_t>> packets;
    std::vector<bool> keyframe;
  };
  // Shared by the two threads, under `mu`.
  std::mutex mu;
  std::condition_variable ready;
  std::deque<Batch> batches;
  bool encoder_done = false;
  bool network_failed = false;
  Result<EncodeStats> encoded = IoError("nothing was encoded");
  std::optional<std::vector<uint32_t>> views;  // the receiver's last report, for the encoder
  net::Request request = net::Request::kNone;
  std::optional<double> retarget;  // a new rate target for the encoder

  std::thread encoder_thread([&] {
    Clock::time_point start;
    double fps = 30;
    uint32_t read = 0;
    // Pacing: each frame is read at its time, as from a camera.
    auto paced = [&](const StreamInfo& info, const std::vector<EncodedFrame>& records, Encoder* encoder) -> Status {
      if (read == 0) start = Clock::now(), fps = info.fps();
      Batch b;
      b.info = info;
      for (const EncodedFrame& e : records) {
        b.packets.push_back(e.packet);
        b.keyframe.push_back(e.keyframe != KeyframeReason::kNone);
      }
      net::Request asked = net::Request::kNone;
      std::optional<std::vector<uint32_t>> held;
      std::optional<double> kbps;
      {
        std::lock_guard<std::mutex> lock(mu);
        if (network_failed) return IoError("the sender stopped");
        batches.push_back(std::move(b));
        asked = request, request = net::Request::kNone;
        held.swap(views);
        kbps.swap(retarget);
      }
      ready.notify_one();
      // What the receiver said applies to the next frame.
      if (held) encoder->AcknowledgeViews(*held);
      if (kbps) KNOTCAST_RETURN_IF_ERROR(encoder->SetTargetKbps(*kbps));
      switch (asked) {
        case net::Request::kKeyframe: encoder->RequestKeyframe(); break;
        case net::Request::kKnotRefresh: encoder->RequestKnotRefresh(); break;
        case net::Request::kNone: break;
      }
      ++read;
      std::this_thread::sleep_until(start + std::chrono::microseconds(int64_t(read * 1e6 / fps)));
      return Status::Ok();
    };
    // An exception must not leave this thread (std::terminate): it ends the
    // stream with its message, as it would on the main thread.
    Result<EncodeStats> es = IoError("nothing was encoded");
    try {
      es = EncodeFile(input, kc, options, paced);
    } catch (const std::exception& e) {
      es = Status(StatusCode::kInternal, std::string("encoder: ") + e.what());
    }
    {
      std::lock_guard<std::mutex> lock(mu);
      encoded = std::move(es);
      encoder_done = true;
    }
    ready.notify_one();
  });

  std::unique_ptr<net::Sender> sender;
  std::optional<RateFollower> follower;
  uint32_t frame = 0;
  Status failed;
  for (;;) {
    std::deque<Batch> todo;
    bool done = false;
    {
      std::unique_lock<std::mutex> lock(mu);
      // Without a sender there is no socket to serve: wait for the first frame.
      if (!sender) ready.wait(lock, [&] { return !batches.empty() || encoder_done; });
      todo.swap(batches);
      done = encoder_done;
    }
    for (Batch& b : todo) {
      if (!sender) {
        auto s = net::Sender::Create(config, b.info);
        if (!s.ok()) {
          failed = s.status();
          break;
        }
        sender = std::move(s.value());
        // Held back anyway: a knot span, a bundle, and up to a report's interval.
        const double fps = b.info.fps();
        const double held_s = (std::max<uint32_t>(b.info.packet_interval, 1) + config.bundle) / fps + 0.5;
        if (follow_link && options.kbps > 0) follower.emplace(options.kbps, fps, held_s);
      }
      std::vector<net::OutgoingRecord> records;
      for (size_t i = 0; i < b.packets.size(); ++i) {
        records.push_back(net::OutgoingRecord{frame++, &b.packets[i], b.keyframe[i]});
        if (follower) follower->Sent(b.packets[i].size());
      }
      failed = sender->Send(records);
      if (!failed.ok()) break;
    }
    if (!failed.ok() || (done && todo.empty())) break;
    if (!sender) continue;
    // Serve the socket for a few milliseconds, then look for new records.
    failed = sender->Service(0.002);
    if (!failed.ok()) break;
    std::vector<uint32_t> held;
    const bool reported = sender->TakeViews(&held);
    const net::Request asked = sender->TakeRequest();
    const std::optional<double> kbps =
        follower ? follower->Update(frame, sender->receiver_frames_out(), Clock::now()) : std::nullopt;
    std::lock_guard<std::mutex> lock(mu);
    if (kbps) retarget = kbps;
    if (reported) views = std::move(held);
    if (asked != net::Request::kNone) request = std::max(request, asked);  // a keyframe covers a refresh
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    network_failed = !failed.ok();
  }
  encoder_thread.join();
  if (!failed.ok()) return failed;
  if (!encoded.ok()) return encoded.status();
  SendResult out;
  out.encode = encoded.value();
  if (!sender) return IoError("nothing was sent");
  KNOTCAST_RETURN_IF_ERROR(sender->Finish(frame));
  out.net = sender->stats();
  out.lowest_kbps = follower ? follower->lowest() : options.kbps;
  out.rate_changes = follower ? follower->changes() : 0;
  out.wire_kbps = out.encode.duration_s > 0 ? out.net.wire_bytes * 8.0 / out.encode.duration_s / 1000.0 : 0;
  return out;
}

Result<ReceiveResult> ReceiveToFile(const net::ReceiverConfig& config, const std::string& output, bool show,
                                    std::atomic<int>* ready, const std::atomic<bool>* stop, AvatarDriver* avatar) {
  auto receiver = net::Receiver::Create(config);
  if (!receiver.ok()) return receiver.status();
  if (ready) ready->store(receiver.value()->port());
  std::unique_ptr<VideoSink> sink;
  ReceiveResult out;
  const bool window = show && std::getenv("DISPLAY") && *std::getenv("DISPLAY");
  if (show && !window) std::fprintf(stderr, "knotcast recv: no display: --show shows nothing\n");
  cv::Mat bgr;
  const Status st = receiver.value()->Run(
      [&](const StreamInfo& info, const net::ReceivedFrame& f) -> Status {
        if (!sink) {
          auto s = avatar ? VideoSink::Create(output, avatar->width(), avatar->height(), info.fps_num, info.fps_den)
                          : VideoSink::Create(output, info.width, info.height, info.fps_num, info.fps_den);
          if (!s.ok()) return s.status();
          sink = std::move(s.value());
          out.stream = info;
        }
        const Image& shown = avatar && f.decoder ? avatar->Drive(*f.decoder) : *f.picture;
        const cv::Mat view(shown.height, shown.width, CV_8UC3, const_cast<uint8_t*>(shown.pixels.data()));
        KNOTCAST_RETURN_IF_ERROR(sink->Write(view));
        if (window) {
          cv::imshow("knotcast", view);
          cv::waitKey(1);
        }
        return Status::Ok();
      },
      stop);
  if (!st.ok()) return st;
  if (!sink) return IoError("no frame arrived");
  KNOTCAST_RETURN_IF_ERROR(sink->Close());
  out.net = receiver.value()->stats();
  return out;
}

size_t LongestRecovery(const Agreement& g, const std::vector<uint32_t>& lost_frames) {
  size_t longest = 0;
  for (size_t i = 0; i < g.same.size(); ++i) {
    if (g.same[i]) continue;
    size_t end = i;
    while (end < g.same.size() && !g.same[end]) ++end;  // [i, end) unequal
    uint32_t last_lost = uint32_t(i);
    for (uint32_t f : lost_frames)
      if (f < end) last_lost = std::max(last_lost, f);
    longest = std::max(longest, end - std::min<size_t>(end, last_lost));
    i = end;
  }
  return longest;
}

Result<Agreement> CompareVideos(const std::string& a, const std::string& b) {
  auto va = VideoSource::Open(a);
  if (!va.ok()) return va.status();
  auto vb = VideoSource::Open(b);
  if (!vb.ok()) return vb.status();
  Agreement g;
  cv::Mat fa, fb;
  size_t run = 0;
  for (;;) {
    const bool ra = va.value()->Read(&fa), rb = vb.value()->Read(&fb);
    if (!ra || !rb) break;
    ++g.frames;
    const bool same = fa.size() == fb.size() && cv::norm(fa, fb, cv::NORM_INF) == 0;
    g.same.push_back(same);
    if (same) {
      ++g.equal;
      if (run > 0) g.unequal_runs.push_back(run);
      run = 0;
    } else {
      ++run;
      g.longest_unequal_run = std::max(g.longest_unequal_run, run);
    }
  }
  if (run > 0) g.unequal_runs.push_back(run);
  return g;
}

}  // namespace knotcast::demo
