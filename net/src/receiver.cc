#include <algorithm>
#include <deque>
#include <map>
#include <optional>

#include "knotcast.pb.h"
#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "knotcast/net.h"
#include "datagram_feed.h"
#include "datagram_seal.h"
#include "seq_window.h"
#include "udp_port.h"

namespace knotcast::net {
namespace {

// Hard limits of ReceiverConfig's caps. Frames ahead of the next one out are
// tracked up to max_frames_ahead; a datagram beyond is refused (it would make
// the receiver hold unbounded state).
constexpr uint32_t kMinFramesAhead = 30, kMaxFramesAhead = 100000;
constexpr size_t kMinBufferedBytes = size_t(1) << 20, kMaxBufferedBytes = size_t(1) << 30;
constexpr double kFragmentPatience_s = 0.02;
// A record whose fragments are still coming one by one (a slow link passes
// a keyframe's burst a fragment at a time: 150 ms each at 64 kbit/s, 1.6 s
// at 6) is waited for at least this long after its last fragment, as long
// as nothing sent after its missing fragments has come: until then they may
// be on their way. (Giving up after fragment_wait_s from its first fragment
// made every keyframe behind a 64 kbit/s link a loss, and the keyframes it
// asked for made the link slower still.) A live stream's next datagram,
// which tells a loss, comes well within it.
constexpr double kTrickleWait_s = 3.0;
// At the end of a stream whose sender went silent, at most this much of the
// frames it still promised is concealed; the rest is cut.
constexpr double kMaxConcealedTail_s = 10.0;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

class ReceiverImpl final : public Receiver {
 public:
  ReceiverImpl(const ReceiverConfig& c, std::unique_ptr<UdpPort> port, std::optional<DatagramSeal> seal)
      : config_(c), port_(std::move(port)), seal_(std::move(seal)), slots_(size_t(c.max_frames_ahead) + 1) {}
  int port() const override { return port_->local_port(); }
  Status Run(const FrameSink& on_frame, const std::atomic<bool>* stop) override;
  const ReceiverStats& stats() const override { return stats_; }

 private:
  friend class FeedImpl;
  struct Slot {
    enum Kind { kUnknown, kEmpty, kRecord } kind = kUnknown;
    uint32_t fragments = 0, have = 0, first_seq = 0;
    std::vector<std::vector<uint8_t>> parts;
    std::vector<uint8_t> got;  // per fragment: received
    uint64_t sent_us = 0;      // of the datagram that last told of this frame
    Clock::time_point first_seen{}, last_seen{};  // its first and its latest fragment
    // When a datagram sent after a missing fragment first came: it is lost
    // or late, not still on its way.
    std::optional<Clock::time_point> gap_seen;
    bool late_nacked = false;  // a missing fragment asked for since the latest came
  };
  void Handle(const UdpPort::Datagram& d);       // as received: opened first when sealed
  void HandlePlain(const UdpPort::Datagram& d);  // in the clear
  // *empties_left: frames the rest of the fragment's datagram may still
  // mark empty (each fragment may name 2 * max_frames_ahead, and a datagram
  // holds up to 65 of them: found in review, 0.64 ms of work a forged one;
  // 26 us with this cap and the window a ring, BM_ReceiverForgedEmptyMarks).
  void Media(const wire::MediaFragment& m, uint64_t* empties_left);
  // Frame `frame`'s slot, for next_out_ <= frame <= next_out_ + max_frames_ahead
  // (the only frames Media takes): the window is a ring, so a forged
  // datagram marking thousands of frames costs an index each, not a search.
  Slot& SlotOf(uint32_t frame) { return slots_[frame % slots_.size()]; }
  Status Output(const FrameSink& sink, bool flush_all);
  Status Emit(const FrameSink& sink, uint32_t frame, const std::vector<uint8_t>* record, bool lost, uint64_t sent_us);
  void SendFeedback(uint32_t request, const std::vector<uint32_t>& nacks);  // to the stream's sender
  // `reply_to`: sealed to echo that sender session instead of the locked one.
  void SendFeedbackTo(const asio::ip::udp::endpoint& to, uint32_t stream_id, const wire::Feedback& f,
                      const SealSalt* reply_to = nullptr);
  // The most frames concealed beyond those heard of: kMaxConcealedTail_s of them.
  uint32_t ConcealedTail() const {
    const double fps = stream_ ? stream_->fps() : 30.0;
    return uint32_t(std::clamp(fps * kMaxConcealedTail_s, 1.0, 1e6));
  }
  uint32_t end_frame() const {  // frames in the stream, when known
    if (end_frames_) return *end_frames_;
    return stream_ && stream_->frame_count > 0 ? stream_->frame_count : UINT32_MAX;
  }

  ReceiverConfig config_;
  std::unique_ptr<UdpPort> port_;
  std::optional<DatagramSeal> seal_;  // with a key: datagrams are opened, feedback sealed
  std::vector<std::pair<SealSalt, Clock::time_point>> hellos_;  // unbound sender sessions answered, and when
  ReceiverStats stats_;
  // The stream: locked onto the sender of the first keyframe fragment.
  std::optional<asio::ip::udp::endpoint> sender_;
  uint32_t stream_id_ = 0;
  std::optional<StreamInfo> stream_;
  std::unique_ptr<Decoder> decoder_;
  std::deque<UdpPort::Datagram> early_;  // datagrams before the lock, replayed after it
  std::vector<Slot> slots_;  // the window from next_out_; a slot nothing was heard of is kUnknown
  size_t buffered_ = 0;
  uint32_t next_out_ = 0;
  uint32_t max_known_ = 0;  // 1 + the highest frame told of
  uint32_t highest_seq_ = 0;
  bool any_seq_ = false;
  SeqWindow seen_;
  std::optional<uint32_t> end_frames_;
  std::optional<Clock::time_point> gap_since_;  // next_out_ unknown while later frames are known
  std::map<uint32_t, Clock::time_point> missing_;  // datagrams of a sequence gap -> when last NACKed
  Clock::time_point missing_since_{};
  Clock::time_point last_request_{}, last_nack_{}, last_report_{};
  std::vector<uint32_t> reported_views_;
  uint32_t want_ = 0;  // request wanted now: 1 refresh, 2 keyframe
  bool gap_request_ = false;  // a sequence gap was seen: ask for a refresh now
  // The jitter buffer under loss: how long a frame is waited for while its
  // datagrams are being NACKed adapts to the repairs' round trip (three of
  // them and a re-ask), within [60 ms, 2 x fragment_wait_s]; fragment_wait_s
  // until a repair has been timed.
  std::map<uint32_t, Clock::time_point> nacked_at_;
  double repair_rtt_s_ = -1;
  // The time between a record's fragments arriving, averaged: how fast the
  // link passes a burst.
  double fragment_spacing_s_ = 0;
  // NACKs of the same datagram come no closer than a repair's round trip
  // (behind a slow link each one more would send it once more).
  double NackInterval() const { return std::max(0.03, 1.25 * repair_rtt_s_); }
  double RepairWait() const {
    if (repair_rtt_s_ < 0) return config_.fragment_wait_s;
    return std::clamp(3 * repair_rtt_s_ + 0.03, std::min(0.06, config_.fragment_wait_s), 2 * config_.fragment_wait_s);
  }
  uint32_t concealed_run_ = 0;
};

void ReceiverImpl::Handle(const UdpPort::Datagram& sealed) {
  if (!seal_) return HandlePlain(sealed);
  auto opened = seal_->Open(sealed.bytes.data(), sealed.bytes.size());
  stats_.rejected = seal_->rejected();
  stats_.replayed = seal_->replayed();
  stats_.unbound = seal_->unbound();
  if (opened.kind == DatagramSeal::Opened::kBound)
    return HandlePlain(UdpPort::Datagram{std::move(opened.plain), sealed.from});
  if (opened.kind != DatagramSeal::Opened::kUnbound) return;
  // Authentic but sealed before its sender heard from this receiver: the
  // stream's first round trip, or another session's capture replayed. Only
  // an answer echoing this receiver's session is taken, so it gets one: an
  // empty feedback (the sender then sends again what it kept), at most once
  // per request interval for each sender session (a few remembered).
  wire::Datagram d;
  if (!d.ParseFromArray(opened.plain.data(), static_cast<int>(opened.plain.size())) || !d.has_media()) return;
  const auto now = Clock::now();
  auto it = std::find_if(hellos_.begin(), hellos_.end(), [&](const auto& h) { return h.first == opened.peer_salt; });
  if (it != hellos_.end() && Seconds(now - it->second) < config_.request_interval_s) return;
  if (it == hellos_.end()) {
    if (hellos_.size() >= 8) hellos_.erase(hellos_.begin());
    it = hellos_.insert(hellos_.end(), {opened.peer_salt, now});
  }
  it->second = now;
  SendFeedbackTo(sealed.from, d.stream_id(), wire::Feedback(), &opened.peer_salt);
}

void ReceiverImpl::HandlePlain(const UdpPort::Datagram& in) {
  wire::Datagram d;
  if (in.bytes.size() > kMaxDatagram || !d.ParseFromArray(in.bytes.data(), static_cast<int>(in.bytes.size())) ||
      d.net_version() != kNetVersion) {
    ++stats_.dropped;
    return;
  }
  if (!sender_) {
    // The first keyframe fragment with a stream header that reads names the stream.
    if (d.has_media() && !d.media().stream_header().empty()) {
      const std::string& h = d.media().stream_header();
      auto info = DecodeStreamHeader(reinterpret_cast<const uint8_t*>(h.data()), h.size());
      if (info.ok()) {
        auto dec = Decoder::Create(info.value(), config_.decoder);
        if (dec.ok()) {
          sender_ = in.from;
          stream_id_ = d.stream_id();
          stream_ = info.value();
          decoder_ = std::move(dec.value());
          std::deque<UdpPort::Datagram> early;
          early.swap(early_);
          HandlePlain(in);
          for (const auto& e : early) HandlePlain(e);
          return;
        }
      }
    }
    if (early_.size() < 256) early_.push_back(in);
    else ++stats_.dropped;
    // Media but no keyframe yet (its fragments were lost): ask whoever sends
    // it for one, without taking it for the stream's sender.
    const auto now = Clock::now();
    if (d.has_media() && Seconds(now - last_request_) >= config_.request_interval_s) {
      last_request_ = now;
      ++stats_.keyframe_requests;
      wire::Feedback f;
      f.set_request(2);
      SendFeedbackTo(in.from, d.stream_id(), f);
    }
    return;
  }
  if (in.from != *sender_ || d.stream_id() != stream_id_) {
    ++stats_.dropped;  // another sender, another stream
    return;
  }
  ++stats_.datagrams;
  stats_.bytes += in.bytes.size();
  if (d.has_media()) {
    uint64_t empties_left = 2 * uint64_t{config_.max_frames_ahead};
    Media(d.media(), &empties_left);
    for (int i = 0; i < d.more_media_size() && i < 64; ++i) Media(d.more_media(i), &empties_left);
  } else if (d.has_end()) {
    // The end may be told before the last frames arrive, but at most
    // kMaxConcealedTail_s beyond the frames heard of: one datagram must not
    // make the receiver conceal (and write) millions of frames.
    if (d.end().frames() <= kMaxFrameCount && d.end().frames() >= next_out_) {
      const uint64_t known = std::max(max_known_, next_out_);
      end_frames_ = uint32_t(std::min<uint64_t>(d.end().frames(), known + ConcealedTail()));
    }
  } else {
    ++stats_.dropped;
  }
}

void ReceiverImpl::Media(const wire::MediaFragment& m, uint64_t* empties_left) {
  const uint32_t frame = m.frame();
  if (!seen_.Accept(m.seq())) {
    ++stats_.duplicates;  // or older than anything still wanted
    ++stats_.dropped;
    return;
  }
  if (any_seq_ && m.seq() < highest_seq_) ++stats_.reordered;
  missing_.erase(m.seq());
  if (auto it = nacked_at_.find(m.seq()); it != nacked_at_.end()) {
    // A NACKed datagram came back: the round trip of a repair, averaged.
    const double rtt = Seconds(Clock::now() - it->second);
    repair_rtt_s_ = repair_rtt_s_ < 0 ? rtt : 0.875 * repair_rtt_s_ + 0.125 * rtt;
    nacked_at_.erase(it);
  }
  if (any_seq_ && m.seq() > highest_seq_ + 1) {
    // A gap: the datagrams in it are asked for again at once (a NACK), as
    // long as they may still be useful.
    // (Clock's epoch as the last NACK: due at once.)
    for (uint32_t q = highest_seq_ + 1; q < m.seq() && missing_.size() < 1024; ++q) missing_[q] = Clock::time_point{};
    missing_since_ = Clock::now();
    // And a knot refresh at once, in case the NACKs come too late: it costs
    // two knot packets' bits, and waiting for the verdict costs the frames
    // sent meanwhile, which predict from what may be lost.
    gap_request_ = true;
  }
  if (!any_seq_ || m.seq() > highest_seq_) highest_seq_ = m.seq(), any_seq_ = true;
  // Everything is checked before it is used.
  if (m.fragments() > kMaxFragments || (m.fragments() > 0 && m.fragment() >= m.fragments()) ||
      m.data().size() > kMaxDatagram || m.empty_before() > config_.max_frames_ahead || m.empty_after() > config_.max_frames_ahead ||
      m.seq() < m.fragment()) {
    ++stats_.dropped;
    return;
  }
  if (frame < next_out_ || frame - next_out_ > config_.max_frames_ahead || frame >= end_frame()) {
    ++stats_.dropped;  // too late, or too far ahead
    return;
  }
  const auto now = Clock::now();
  auto tell_empty = [&](uint32_t f) {
    if (f >= end_frame()) return;
    Slot& s = SlotOf(f);
    if (s.kind == Slot::kUnknown) s.kind = Slot::kEmpty, s.sent_us = m.sent_us();
  };
  // Only frames still to come and within max_frames_ahead are marked.
  const uint32_t before = std::min<uint32_t>(m.empty_before(), frame - next_out_);
  const uint32_t after = std::min<uint32_t>(m.empty_after(), next_out_ + config_.max_frames_ahead - frame);
  for (uint32_t k = 1; k <= before && *empties_left > 0; ++k, --*empties_left) tell_empty(frame - k);
  for (uint32_t k = 1; k <= after && *empties_left > 0; ++k, --*empties_left) tell_empty(frame + k);
  max_known_ = std::max(max_known_, std::min(end_frame(), frame + after + 1));
  Slot& s = SlotOf(frame);
  if (m.fragments() == 0) {
    if (s.kind == Slot::kUnknown) s.kind = Slot::kEmpty, s.sent_us = m.sent_us();
    return;
  }
  if (s.kind == Slot::kEmpty) s = Slot();  // told of as empty by a datagram that came first: a record wins
  if (s.kind == Slot::kUnknown) {
    if (buffered_ + size_t(m.fragments()) * 64 > config_.max_buffered_bytes) {
      ++stats_.dropped;
      return;
    }
    s.kind = Slot::kRecord;
    s.fragments = m.fragments();
    s.first_seq = m.seq() - m.fragment();
    s.parts.assign(m.fragments(), {});
    s.got.assign(m.fragments(), 0);
    s.first_seen = s.last_seen = now;
    buffered_ += size_t(m.fragments()) * 64;
  }
  if (s.fragments != m.fragments() || s.first_seq != m.seq() - m.fragment()) {
    ++stats_.dropped;  // disagrees with the fragments before it
    return;
  }
  if (s.got[m.fragment()]) {
    ++stats_.dropped;  // the same fragment under another sequence number
    return;
  }
  if (buffered_ + m.data().size() > config_.max_buffered_bytes) {
    ++stats_.dropped;
    return;
  }
  if (s.have > 0) {
    const double spacing = std::min(Seconds(now - s.last_seen), 2.0);
    fragment_spacing_s_ = fragment_spacing_s_ <= 0 ? spacing : 0.875 * fragment_spacing_s_ + 0.125 * spacing;
  }
  s.last_seen = now;
  s.late_nacked = false;
  s.got[m.fragment()] = 1;
  s.parts[m.fragment()].assign(m.data().begin(), m.data().end());
  buffered_ += m.data().size();
  ++s.have;
  s.sent_us = std::max(s.sent_us, m.sent_us());
}

void ReceiverImpl::SendFeedbackTo(const asio::ip::udp::endpoint& to, uint32_t stream_id, const wire::Feedback& f,
                                  const SealSalt* reply_to) {
  wire::Datagram d;
  d.set_net_version(kNetVersion);
  d.set_stream_id(stream_id);
  *d.mutable_feedback() = f;
  const std::string bytes = d.SerializeAsString();
  std::vector<uint8_t> out(bytes.begin(), bytes.end());
  if (seal_) out = reply_to ? seal_->SealReply(out, *reply_to) : seal_->Seal(out);
  (void)port_->SendTo(to, out);  // feedback may be lost
}

void ReceiverImpl::SendFeedback(uint32_t request, const std::vector<uint32_t>& nacks) {
  if (!sender_) return;
  wire::Feedback f;
  f.set_request(request);
  for (uint32_t s : nacks) f.add_nack(s);
  f.set_frames_out(next_out_);
  if (decoder_)
    for (uint32_t v : decoder_->StoredViews()) f.add_views(v);
  SendFeedbackTo(*sender_, stream_id_, f);
}

Status ReceiverImpl::Emit(const FrameSink& sink, uint32_t frame, const std::vector<uint8_t>* record, bool lost,
                          uint64_t sent_us) {
  bool concealed = lost;
  if (lost) {
    decoder_->DecodeLost();
  } else {
    const Status st = decoder_->Decode(record ? record->data() : nullptr, record ? record->size() : 0);
    if (!st.ok()) {
      ++stats_.decode_errors;
      concealed = true;
      // A knot packet refused after a loss predicted from what was lost: a
      // knot refresh puts that right. A refused refresh or update names a
      // view the receiver lacks: only a keyframe does.
      wire::Packet p;
      const bool parsed = record && p.ParseFromArray(record->data(), static_cast<int>(record->size()));
      const bool needs_view = !parsed || p.body_case() != wire::Packet::kParams;
      want_ = std::max(want_, needs_view ? 2u : 1u);
    }
  }
  if (!decoder_->has_view()) want_ = 2;
  else if (want_ == 0 && !decoder_->knots_in_sync()) want_ = 1;
  else if (want_ != 0 && decoder_->knots_in_sync() && !concealed && record && !record->empty()) want_ = 0;
  ReceivedFrame out;
  out.index = frame;
  out.picture = &decoder_->picture();
  out.decoder = decoder_.get();
  out.concealed = concealed;
  if (!lost && sent_us > 0) {
    out.latency_s = double(int64_t(NowMicros()) - int64_t(sent_us)) / 1e6;
    stats_.latencies_s.push_back(out.latency_s);
  }
  ++stats_.frames;
  if (concealed) {
    ++stats_.concealed;
    ++concealed_run_;
    stats_.longest_freeze_s = std::max(stats_.longest_freeze_s, concealed_run_ / std::max(0.1, stream_->fps()));
  } else {
    concealed_run_ = 0;
  }
  ++next_out_;
  return sink(*stream_, out);
}

// Frames go out in order as soon as they are known: a record complete, or
// empty; a frame nothing was heard of is lost once a later one has been
// waited past for reorder_wait_s; a record with fragments missing is NACKed
// and waited for up to fragment_wait_s.
Status ReceiverImpl::Output(const FrameSink& sink, bool flush_all) {
  if (!decoder_) return Status::Ok();
  const auto now = Clock::now();
  std::vector<uint32_t> nacks;
  // The next record's fragments are still coming one by one, none known
  // lost: a request now would only put another keyframe behind them on a
  // link already full (behind 6 kbit/s, 18 keyframe requests before the
  // first keyframe was through).
  bool trickling = false;
  while (next_out_ < end_frame()) {
    Slot* s = &SlotOf(next_out_);
    if (s->kind == Slot::kUnknown) s = nullptr;
    Status emitted = Status::Ok();
    bool lost = false;
    if (s && s->kind == Slot::kEmpty) {
      emitted = Emit(sink, next_out_, nullptr, false, s->sent_us);
    } else if (s && s->kind == Slot::kRecord && s->have == s->fragments) {
      std::vector<uint8_t> record;
      for (const auto& p : s->parts) record.insert(record.end(), p.begin(), p.end());
      emitted = Emit(sink, next_out_, &record, false, s->sent_us);
    } else if (s && s->kind == Slot::kRecord) {
      bool evident = false;  // a datagram sent after a missing fragment came
      for (uint32_t i = 0; i < s->fragments && !evident; ++i) evident = !s->got[i] && highest_seq_ > s->first_seq + i;
      if (evident && !s->gap_seen) s->gap_seen = now;
      const double trickle = std::max(kFragmentPatience_s, 2 * fragment_spacing_s_);
      const bool waiting = s->gap_seen ? Seconds(now - *s->gap_seen) < RepairWait()
                                       : Seconds(now - s->last_seen) < std::max(kTrickleWait_s, RepairWait() + trickle);
      if (!flush_all && waiting) {
        // A fragment is missing once a later datagram came, or a while
        // after the latest one (the rest of a burst may still be on its
        // way): that is asked for once until another fragment comes.
        const bool late = !s->late_nacked && Seconds(now - s->last_seen) >= trickle;
        for (uint32_t i = 0; i < s->fragments && nacks.size() < 512; ++i)
          if (!s->got[i] && (late || highest_seq_ > s->first_seq + i)) nacks.push_back(s->first_seq + i);
        if (late && !nacks.empty() && Seconds(now - last_nack_) >= NackInterval()) s->late_nacked = true;
        trickling = !s->gap_seen;
        break;
      }
      lost = true;
    } else {
      if (!flush_all && max_known_ <= next_out_ && !end_frames_) break;  // nothing later heard of yet
      if (!gap_since_) gap_since_ = now;
      // While datagrams of a gap are being asked for, the frame may be in one.
      const double wait = missing_.empty() ? config_.reorder_wait_s : RepairWait();
      if (!flush_all && Seconds(now - *gap_since_) < wait) break;
      lost = true;
    }
    if (lost) emitted = Emit(sink, next_out_, nullptr, true, 0);
    // A run of lost frames is waited for once: the gap stays open while the
    // frames after it are unknown too.
    if (!lost) gap_since_.reset();
    // The frame is out (Emit moved next_out_ on, whatever the sink said): its
    // slot is free for the frame max_frames_ahead + 1 later, even when the
    // sink's error ends this call.
    if (s) {
      for (const auto& p : s->parts) buffered_ -= std::min(buffered_, p.size());
      buffered_ -= std::min(buffered_, size_t(s->fragments) * 64);
      *s = Slot();
    }
    KNOTCAST_RETURN_IF_ERROR(emitted);
  }
  if (gap_request_) {
    want_ = std::max(want_, 1u);
    gap_request_ = false;
  }
  // Datagrams of a gap: NACKed at once, again every NackInterval(), given up after RepairWait().
  if (!missing_.empty() && Seconds(now - missing_since_) > RepairWait() + config_.reorder_wait_s) missing_.clear(), nacked_at_.clear();
  for (const auto& [q, at] : missing_)
    if (Seconds(now - at) >= NackInterval() && nacks.size() < 512) nacks.push_back(q);
  const bool nack_due = !nacks.empty() && Seconds(now - last_nack_) >= NackInterval();
  const bool request_due = want_ != 0 && !trickling && Seconds(now - last_request_) >= config_.request_interval_s;
  const std::vector<uint32_t> views = decoder_->StoredViews();
  const bool report_due = views != reported_views_ || Seconds(now - last_report_) >= config_.report_interval_s;
  if (nack_due || request_due || report_due) {
    last_report_ = now;
    reported_views_ = views;
    if (nack_due) {
      last_nack_ = now, stats_.nacks += nacks.size();
      for (uint32_t q : nacks) {
        if (auto it = missing_.find(q); it != missing_.end()) it->second = now;
        if (nacked_at_.size() < 4096) nacked_at_.emplace(q, now);  // the first NACK's time
      }
    }
    if (request_due) {
      last_request_ = now;
      (want_ == 2 ? stats_.keyframe_requests : stats_.refresh_requests) += 1;
    }
    SendFeedback(request_due ? want_ : 0, nack_due ? nacks : std::vector<uint32_t>());
  }
  return Status::Ok();
}

Status ReceiverImpl::Run(const FrameSink& sink, const std::atomic<bool>* stop) {
  auto last_heard = Clock::now();
  bool heard = false;
  for (;;) {
    if (stop && stop->load()) return Status::Ok();
    if (decoder_ && next_out_ >= end_frame()) {
      // The last word: every frame is out (frames_out), so the sender need
      // not repeat its end nor linger for NACKs.
      SendFeedback(0, {});
      return Status::Ok();
    }
    if (auto d = port_->Receive(std::chrono::milliseconds(5))) {
      const uint64_t before = stats_.datagrams;
      Handle(*d);
      // Only a datagram of the stream counts: junk at the port must not keep
      // a receiver waiting for a stream for ever (found in review).
      if (stats_.datagrams != before) last_heard = Clock::now(), heard = true;
    }
    const double idle = Seconds(Clock::now() - last_heard);
    if (!heard && idle > config_.first_timeout_s) {
      const uint64_t refused = stats_.dropped + stats_.rejected + stats_.unbound;
      return IoError(refused ? "no stream arrived (" + std::to_string(refused) +
                                   " datagrams refused or not of a stream)"
                             : std::string("no stream arrived"));
    }
    if (heard && idle > config_.idle_timeout_s) {
      stats_.ended_by_silence = true;
      // The sender is gone: what is known goes out, the rest of a stream of
      // known length is concealed, up to kMaxConcealedTail_s of it: a header
      // may claim up to kMaxFrameCount frames that will never come.
      if (end_frame() != UINT32_MAX) {
        if (end_frame() > max_known_ && end_frame() - max_known_ > ConcealedTail())
          end_frames_ = std::max(max_known_, next_out_);
        KNOTCAST_RETURN_IF_ERROR(Output(sink, true));
      }
      return Status::Ok();
    }
    KNOTCAST_RETURN_IF_ERROR(Output(sink, false));
  }
}

class FeedImpl final : public DatagramFeed {
 public:
  explicit FeedImpl(std::unique_ptr<ReceiverImpl> r) : r_(std::move(r)) {}
  Status Feed(const uint8_t* bytes, size_t size, uint16_t from_port, const Receiver::FrameSink& sink, bool flush) override {
    UdpPort::Datagram d;
    d.bytes.assign(bytes, bytes + size);
    d.from = asio::ip::udp::endpoint(asio::ip::address_v4::loopback(), from_port);
    r_->Handle(d);
    // Flushing conceals up to the stream's end, as Run() does at the end:
    // only when the end is known, and not for millions of frames a header
    // may claim (the fuzzer's inputs are a few hundred frames at most).
    const bool bounded = r_->end_frame() != UINT32_MAX && r_->end_frame() - r_->next_out_ <= 10000;
    return r_->Output(sink, flush && bounded);
  }
  const ReceiverStats& stats() const override { return r_->stats(); }

 private:
  std::unique_ptr<ReceiverImpl> r_;
};

}  // namespace

Result<std::unique_ptr<DatagramFeed>> DatagramFeed::Create(const ReceiverConfig& config) {
  auto r = Receiver::Create(config);
  if (!r.ok()) return r.status();
  return std::unique_ptr<DatagramFeed>(new FeedImpl(
      std::unique_ptr<ReceiverImpl>(static_cast<ReceiverImpl*>(std::move(r).value().release()))));
}

Result<std::unique_ptr<Receiver>> Receiver::Create(const ReceiverConfig& config) {
  if (!(config.reorder_wait_s >= 0 && config.reorder_wait_s <= 10) ||
      !(config.fragment_wait_s >= 0 && config.fragment_wait_s <= 10) ||
      !(config.request_interval_s > 0 && config.request_interval_s <= 10) ||
      !(config.report_interval_s > 0 && config.report_interval_s <= 60) ||
      !(config.idle_timeout_s > 0 && config.idle_timeout_s <= 3600) ||
      !(config.first_timeout_s > 0 && config.first_timeout_s <= 3600))
    return InvalidArgument("receiver timing out of range");
  if (config.max_buffered_bytes < kMinBufferedBytes || config.max_buffered_bytes > kMaxBufferedBytes)
    return InvalidArgument("max_buffered_bytes must be 1 MB..1 GB");
  if (config.max_frames_ahead < kMinFramesAhead || config.max_frames_ahead > kMaxFramesAhead)
    return InvalidArgument("max_frames_ahead must be 30..100000");
  KNOTCAST_RETURN_IF_ERROR(ValidateDecoderConfig(config.decoder));
  std::optional<DatagramSeal> seal;
  if (!config.key.empty()) {
    auto s = DatagramSeal::Create(config.key, 1);
    if (!s.ok()) return s.status();
    seal = std::move(s).value();
  }
  auto port = UdpPort::Open(config.port);
  if (!port.ok()) return port.status();
  return std::unique_ptr<Receiver>(new ReceiverImpl(config, std::move(port.value()), std::move(seal)));
}

}  // namespace knotcast::net
