#include "streaming.h"

#include <chrono>
#include <cstdlib>
#include <optional>
#include <thread>

#include <opencv2/core.hpp>
#include <opencv2/highgui.hpp>

#include "video_io.h"

namespace knotcast::demo {

Result<SendResult> SendFile(const std::string& input, const net::SenderConfig& config, const EncodeOptions& options,
                            const std::string& kc) {
  std::unique_ptr<net::Sender> sender;
  SendResult out;
  uint32_t frame = 0;
  using Clock = std::chrono::steady_clock;
  Clock::time_point start;
  double fps = 30;
  auto live = [&](const StreamInfo& info, const std::vector<EncodedFrame>& records) -> Status {
    if (!sender) {
      auto s = net::Sender::Create(config, info);
      if (!s.ok()) return s.status();
      sender = std::move(s.value());
      start = Clock::now();
      fps = info.fps();
    }
    std::vector<net::OutgoingRecord> batch;
    for (const EncodedFrame& e : records)
      batch.push_back(net::OutgoingRecord{frame++, &e.packet, e.keyframe != KeyframeReason::kNone});
    return sender->Send(batch);
  };
  // What the receiver said applies to the next frame.
  auto listen = [&](Encoder* encoder) {
    std::vector<uint32_t> views;
    if (sender->TakeViews(&views)) encoder->AcknowledgeViews(views);
    switch (sender->TakeRequest()) {
      case net::Request::kKeyframe: encoder->RequestKeyframe(); break;
      case net::Request::kKnotRefresh: encoder->RequestKnotRefresh(); break;
      case net::Request::kNone: break;
    }
  };
  // Pacing: each frame is read at its time; meanwhile the sender serves its socket.
  uint32_t read = 0;
  auto paced = [&](const StreamInfo& info, const std::vector<EncodedFrame>& records, Encoder* encoder) -> Status {
    KNOTCAST_RETURN_IF_ERROR(live(info, records));
    ++read;
    const auto due = start + std::chrono::microseconds(int64_t(read * 1e6 / fps));
    const double wait = std::chrono::duration<double>(due - Clock::now()).count();
    KNOTCAST_RETURN_IF_ERROR(sender->Service(std::max(0.0, wait)));
    listen(encoder);
    return Status::Ok();
  };
  auto es = EncodeFile(input, kc, options, paced);
  if (!es.ok()) return es.status();
  out.encode = es.value();
  if (!sender) return IoError("nothing was sent");
  KNOTCAST_RETURN_IF_ERROR(sender->Finish(frame));
  out.net = sender->stats();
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
