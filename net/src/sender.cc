#include <algorithm>
#include <deque>
#include <map>
#include <optional>
#include <queue>
#include <random>

#include "datagram_seal.h"
#include "impairment.h"
#include "knotcast.pb.h"
#include "knotcast/container.h"
#include "knotcast/net.h"
#include "udp_port.h"

namespace knotcast::net {
namespace {

std::vector<uint8_t> Serialize(const wire::Datagram& d) {
  const std::string s = d.SerializeAsString();
  return std::vector<uint8_t>(s.begin(), s.end());
}

class SenderImpl final : public Sender {
 public:
  SenderImpl(const SenderConfig& c, const StreamInfo& s, std::unique_ptr<UdpPort> port, asio::ip::udp::endpoint peer,
             std::optional<DatagramSeal> seal)
      : config_(c), stream_(s), port_(std::move(port)), peer_(std::move(peer)), link_(c.impairment), seal_(std::move(seal)) {
    stream_id_ = c.stream_id;
    if (stream_id_ == 0) {
      std::random_device rd;
      while (stream_id_ == 0) stream_id_ = rd();
    }
    header_ = EncodeStreamHeader(s);
  }

  Status Send(const std::vector<OutgoingRecord>& records) override;
  Status Service(double seconds) override;
  Request TakeRequest() override {
    const Request r = request_;
    request_ = Request::kNone;
    return r;
  }
  bool TakeViews(std::vector<uint32_t>* views) override {
    if (!views_fresh_) return false;
    *views = views_;
    views_fresh_ = false;
    return true;
  }
  uint32_t receiver_frames_out() const override { return receiver_frames_out_; }
  Status Finish(uint32_t frames, double linger_s) override;
  uint32_t stream_id() const override { return stream_id_; }
  const SenderStats& stats() const override { return stats_; }

 private:
  struct Due {
    uint64_t at_us;
    uint64_t order;
    std::vector<uint8_t> bytes;
    bool operator>(const Due& o) const { return at_us != o.at_us ? at_us > o.at_us : order > o.order; }
  };
  // Hands a datagram to the (impaired) link.
  // `frame`: the media frame the datagram carries (for SenderStats::lost_frames), or -1.
  void Enqueue(std::vector<uint8_t> bytes, int64_t frame = -1);
  Status SendDue();
  void HandleFeedback(const UdpPort::Datagram& d);
  Status SendRecord(uint32_t frame, const std::vector<uint8_t>& data, bool keyframe, uint32_t empty_before,
                    uint32_t empty_after);
  void FlushBundle();  // the knot packets held for a bundle go out in one datagram
  wire::Datagram Base() const {
    wire::Datagram d;
    d.set_net_version(kNetVersion);
    d.set_stream_id(stream_id_);
    return d;
  }

  SenderConfig config_;
  StreamInfo stream_;
  std::unique_ptr<UdpPort> port_;
  asio::ip::udp::endpoint peer_;
  ImpairedLink link_;
  std::optional<DatagramSeal> seal_;  // with a key: what goes out is sealed, what comes in opened
  uint32_t stream_id_ = 0;
  std::vector<uint8_t> header_;
  uint32_t seq_ = 0;
  uint32_t pending_empty_ = 0;  // empty records not yet told of
  uint32_t next_frame_ = 0;     // the frame after the last one handed over
  uint32_t newest_frame_ = 0;   // the last frame of the last batch handed over
  uint32_t receiver_frames_out_ = 0;  // the most frames the receiver has said it put out
  std::priority_queue<Due, std::vector<Due>, std::greater<Due>> queue_;
  uint64_t order_ = 0;
  // Fragments of large records, for NACKs: seq -> (sent at, bytes).
  struct Kept {
    uint64_t kept_us;
    uint64_t resent_us;
    std::vector<uint8_t> bytes;
    uint32_t frame;
  };
  std::map<uint32_t, Kept> kept_;
  Request request_ = Request::kNone;
  SenderStats stats_;
  std::vector<uint32_t> views_;  // the receiver's last report of the views it holds
  bool views_fresh_ = false;
  std::vector<wire::MediaFragment> bundle_;  // knot packets held for the next bundle
  size_t bundle_bytes_ = 0;
};

void SenderImpl::FlushBundle() {
  if (bundle_.empty()) return;
  wire::Datagram d = Base();
  for (size_t i = 0; i < bundle_.size(); ++i) {
    wire::MediaFragment* m = i == 0 ? d.mutable_media() : d.add_more_media();
    *m = bundle_[i];
    m->set_seq(seq_++);
    m->set_sent_us(NowMicros());
  }
  bundle_.clear();
  bundle_bytes_ = 0;
  std::vector<uint8_t> bytes = Serialize(d);
  const uint32_t frame = d.media().frame();
  kept_[d.media().seq()] = Kept{NowMicros(), 0, bytes, frame};  // a NACK of any of its records resends it all
  for (int i = 0; i < d.more_media_size(); ++i) kept_[d.more_media(i).seq()] = Kept{NowMicros(), 0, bytes, frame};
  Enqueue(std::move(bytes), frame);
}

void SenderImpl::Enqueue(std::vector<uint8_t> bytes, int64_t frame) {
  // Sealed once: a copy the link duplicates is a replay of the same bytes; a
  // resend after a NACK is sealed again under a new counter.
  if (seal_) bytes = seal_->Seal(bytes);
  const uint64_t now = NowMicros();
  const std::vector<uint64_t> times = link_.Schedule(bytes.size(), now);
  if (times.empty()) {
    ++stats_.impaired_lost;
    // The newest frame handed over when the loss happened: the burst's time
    // in frames (a span's record goes out with its last frame).
    if (frame >= 0 && stats_.lost_frames.size() < 100000)
      stats_.lost_frames.push_back(std::max(uint32_t(frame), newest_frame_));
  }
  for (size_t i = 0; i < times.size(); ++i) queue_.push(Due{times[i], order_++, bytes});
}

Status SenderImpl::SendDue() {
  const uint64_t now = NowMicros();
  while (!queue_.empty() && queue_.top().at_us <= now) {
    Due d = queue_.top();
    queue_.pop();
    size_t at = 0;
    if (link_.Tamper(d.bytes.size(), &at)) d.bytes[at] ^= 0x20, ++stats_.tampered;
    KNOTCAST_RETURN_IF_ERROR(port_->SendTo(peer_, d.bytes));
    ++stats_.datagrams;
    stats_.wire_bytes += d.bytes.size() + kUdpIpOverhead;
  }
  return Status::Ok();
}

Status SenderImpl::SendRecord(uint32_t frame, const std::vector<uint8_t>& data, bool keyframe, uint32_t empty_before,
                              uint32_t empty_after) {
  wire::Datagram d = Base();
  wire::MediaFragment* m = d.mutable_media();
  m->set_frame(frame);
  m->set_empty_before(empty_before);
  m->set_empty_after(empty_after);
  m->set_timestamp(static_cast<uint32_t>(uint64_t(frame) * 90000 * stream_.fps_den / std::max(1u, stream_.fps_num)));
  if (keyframe) m->set_stream_header(header_.data(), header_.size());
  m->set_seq(UINT32_MAX);
  m->set_fragment(kMaxFragments);
  m->set_fragments(kMaxFragments);
  m->set_sent_us(UINT64_MAX);
  // What a fragment's bytes may take: the datagram less everything else at its largest.
  const size_t overhead = d.ByteSizeLong() + 4;
  if (overhead >= kMaxDatagram) return Status(StatusCode::kInternal, "datagram overhead too large");
  const size_t chunk = kMaxDatagram - overhead;
  const size_t count = data.empty() ? 0 : (data.size() + chunk - 1) / chunk;
  if (count > kMaxFragments) return InvalidArgument("record too large to send");
  m->set_fragments(static_cast<uint32_t>(count));
  // A knot packet small enough joins the bundle (with bundle > 1); anything
  // else first sends the bundle, so that records go out in order.
  if (config_.bundle > 1 && count == 1 && !keyframe && bundle_bytes_ + data.size() + 40 < kMaxDatagram - 64) {
    m->set_seq(0);
    m->set_fragment(0);
    m->set_data(data.data(), data.size());
    bundle_.push_back(*m);
    bundle_bytes_ += data.size() + 40;
    if (bundle_.size() >= size_t(config_.bundle)) FlushBundle();
    return Status::Ok();
  }
  FlushBundle();
  const uint64_t now = NowMicros();
  for (size_t i = 0; i < std::max<size_t>(count, 1); ++i) {
    m->set_seq(seq_++);
    m->set_fragment(static_cast<uint32_t>(i));
    m->set_sent_us(NowMicros());
    if (count > 0) {
      const size_t from = i * chunk, to = std::min(data.size(), from + chunk);
      m->set_data(data.data() + from, to - from);
    }
    std::vector<uint8_t> bytes = Serialize(d);
    kept_[m->seq()] = Kept{now, 0, bytes, frame};  // for NACKs
    Enqueue(std::move(bytes), frame);
  }
  return Status::Ok();
}

// Each record goes with the count of empty records before it not yet told
// of and of those right after it in the batch; a batch of empty records
// only is told of by the next datagram, or after a tenth of a second by an
// announcement of its own (fragments 0).
Status SenderImpl::Send(const std::vector<OutgoingRecord>& records) {
  if (!records.empty()) newest_frame_ = records.back().frame;
  for (size_t i = 0; i < records.size(); ++i) {
    const OutgoingRecord& r = records[i];
    if (r.frame != next_frame_) return InvalidArgument("records must come in frame order without gaps");
    ++next_frame_;
    if (!r.data || r.data->empty()) {
      ++pending_empty_;
      continue;
    }
    uint32_t after = 0;
    while (i + 1 + after < records.size() &&
           (!records[i + 1 + after].data || records[i + 1 + after].data->empty()))
      ++after;
    KNOTCAST_RETURN_IF_ERROR(SendRecord(r.frame, *r.data, r.keyframe, pending_empty_, after));
    pending_empty_ = 0;
    next_frame_ += after;
    i += after;
  }
  const double fps = std::max(1.0, stream_.fps());
  if (pending_empty_ > 0 && pending_empty_ >= fps / 10.0) {
    KNOTCAST_RETURN_IF_ERROR(SendRecord(next_frame_ - 1, {}, false, pending_empty_ - 1, 0));
    pending_empty_ = 0;
  }
  // Forget fragments too old to be worth resending.
  const uint64_t now = NowMicros(), keep = uint64_t(config_.retransmit_s * 1e6);
  while (!kept_.empty() && kept_.begin()->second.kept_us + keep < now) kept_.erase(kept_.begin());
  return SendDue();
}

void SenderImpl::HandleFeedback(const UdpPort::Datagram& sealed) {
  UdpPort::Datagram in;
  if (seal_) {
    const bool was_locked = seal_->locked();
    auto opened = seal_->Open(sealed.bytes.data(), sealed.bytes.size());
    // Feedback that does not echo this session (a replay of another) is refused.
    stats_.rejected = seal_->rejected() + seal_->unbound();
    if (opened.kind != DatagramSeal::Opened::kBound) return;
    if (!was_locked && sealed.from == peer_) {
      // The receiver's first word: until now it has taken nothing (what went
      // out did not echo its session), so everything kept goes again, sealed
      // for it.
      for (auto& [seq, kept] : kept_) {
        kept.resent_us = NowMicros();
        ++stats_.retransmitted;
        Enqueue(kept.bytes, kept.frame);
      }
    }
    in = UdpPort::Datagram{std::move(opened.plain), sealed.from};
  } else {
    in = sealed;
  }
  wire::Datagram d;
  if (in.from != peer_ || !d.ParseFromArray(in.bytes.data(), static_cast<int>(in.bytes.size())) ||
      d.net_version() != kNetVersion || d.stream_id() != stream_id_ || !d.has_feedback()) {
    ++stats_.dropped;
    return;
  }
  const wire::Feedback& f = d.feedback();
  receiver_frames_out_ = std::max(receiver_frames_out_, f.frames_out());
  if (f.request() == 2) {
    ++stats_.keyframe_requests;
    request_ = Request::kKeyframe;
  } else if (f.request() == 1) {
    ++stats_.refresh_requests;
    if (request_ == Request::kNone) request_ = Request::kKnotRefresh;
  }
  if (f.views_size() > 0 && f.views_size() <= kMaxViews) {
    views_.assign(f.views().begin(), f.views().end());
    views_fresh_ = true;
  }
  const uint64_t now = NowMicros();
  for (int i = 0; i < f.nack_size() && i < 4096; ++i) {
    ++stats_.nacks;
    auto it = kept_.find(f.nack(i));
    if (it == kept_.end() || it->second.resent_us + 20000 > now) continue;  // gone, or resent a moment ago
    it->second.resent_us = now;
    ++stats_.retransmitted;
    Enqueue(it->second.bytes, it->second.frame);
  }
}

Status SenderImpl::Service(double seconds) {
  const auto end = Clock::now() + std::chrono::microseconds(int64_t(std::max(0.0, seconds) * 1e6));
  for (;;) {
    // What the receiver said is read first, even with no time to wait: a
    // sender behind its frame rate (a slow machine, a busy core) still
    // answers NACKs and requests. A few hundred at most per call, so that a
    // flood of datagrams cannot hold it.
    for (int n = 0; n < 256; ++n) {
      auto d = port_->TryReceive();
      if (!d) break;
      HandleFeedback(*d);
    }
    KNOTCAST_RETURN_IF_ERROR(SendDue());
    const auto now = Clock::now();
    if (now >= end) return Status::Ok();
    auto wait = end - now;
    if (!queue_.empty()) {
      const auto due = std::chrono::microseconds(int64_t(queue_.top().at_us) - int64_t(NowMicros()));
      wait = std::min<Clock::duration>(wait, std::max<Clock::duration>(due, Clock::duration::zero()));
    }
    if (auto d = port_->Receive(wait)) HandleFeedback(*d);
  }
}

constexpr int kMaxDrain_s = 30;
constexpr double kEndRepeat_s = 0.02;

Status SenderImpl::Finish(uint32_t frames, double linger_s) {
  FlushBundle();
  if (pending_empty_ > 0) {
    KNOTCAST_RETURN_IF_ERROR(SendRecord(next_frame_ - 1, {}, false, pending_empty_ - 1, 0));
    pending_empty_ = 0;
  }
  wire::Datagram d = Base();
  d.mutable_end()->set_frames(frames);
  d.mutable_end()->set_last_seq(seq_ == 0 ? 0 : seq_ - 1);
  const std::vector<uint8_t> bytes = Serialize(d);
  for (int i = 0; i < 3; ++i) {  // three times: the end may be lost too
    Enqueue(bytes);
    KNOTCAST_RETURN_IF_ERROR(Service(0.02));
  }
  // What a slow link still holds goes out before the linger starts (behind
  // a 16 kbit/s bottleneck the last seconds of a stream were never sent),
  // up to kMaxDrain_s.
  const auto drain_end = Clock::now() + std::chrono::seconds(kMaxDrain_s);
  while (!queue_.empty() && Clock::now() < drain_end) KNOTCAST_RETURN_IF_ERROR(Service(0.01));
  // Through the linger the end goes again every kEndRepeat_s (a burst of
  // loss over the first three left the receiver to end by silence, without
  // the stream's last frames), until the receiver says it has put out every
  // frame: then nothing it could ask for is left.
  const auto linger_end = Clock::now() + std::chrono::microseconds(int64_t(std::max(0.0, linger_s) * 1e6));
  for (;;) {
    const double left = std::chrono::duration<double>(linger_end - Clock::now()).count();
    KNOTCAST_RETURN_IF_ERROR(Service(std::min(left, kEndRepeat_s)));
    if (left <= kEndRepeat_s || receiver_frames_out_ >= frames) return Status::Ok();
    Enqueue(bytes);
  }
}

}  // namespace

Result<std::unique_ptr<Sender>> Sender::Create(const SenderConfig& config, const StreamInfo& stream) {
  KNOTCAST_RETURN_IF_ERROR(ValidateStreamInfo(stream));
  auto peer = UdpPort::Resolve(config.host, config.port);
  if (!peer.ok()) return peer.status();
  if (!(config.retransmit_s >= 0 && config.retransmit_s <= 60)) return InvalidArgument("retransmit_s must be 0..60");
  if (config.bundle < 1 || config.bundle > 16) return InvalidArgument("bundle must be 1..16");
  KNOTCAST_RETURN_IF_ERROR(CheckImpairment(config.impairment));
  std::optional<DatagramSeal> seal;
  if (!config.key.empty()) {
    auto s = DatagramSeal::Create(config.key, 0);
    if (!s.ok()) return s.status();
    seal = std::move(s).value();
  }
  auto port = UdpPort::Open(0, &peer.value());
  if (!port.ok()) return port.status();
  return std::unique_ptr<Sender>(new SenderImpl(config, stream, std::move(port.value()), peer.value(), std::move(seal)));
}

}  // namespace knotcast::net
