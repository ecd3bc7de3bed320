// Streaming a knotcast stream over UDP (standalone Asio inside, plain types
// here): a Sender packetises the encoder's records into datagrams of at
// most 1200 bytes, a Receiver puts them back in order, conceals what is lost
// and asks the sender for what it needs (a keyframe, a knot refresh, missing
// fragments). Both run on the caller's thread, one thread each. The sender
// sends what is due only while the caller is in Send or Service: an app
// whose encoder can take longer than a frame (a refresh: 100-150 ms of AV1
// encodes) encodes on another thread, as knotcast send does.
#ifndef KNOTCAST_NET_H_
#define KNOTCAST_NET_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "knotcast/decoder.h"
#include "knotcast/image.h"
#include "knotcast/status.h"
#include "knotcast/stream.h"

namespace knotcast::net {

constexpr uint32_t kNetVersion = 1;
constexpr size_t kMaxDatagram = 1200;        // bytes of UDP payload
constexpr uint32_t kMaxFragments = 4096;      // of one record: 4.9 MB at most
constexpr size_t kUdpIpOverhead = 28;         // IPv4 and UDP headers, counted in on-wire figures

// Network impairment applied by the sender to what it sends (tests and
// demos), seeded: the same seed gives the same losses.
struct Impairment {
  double loss = 0;         // fraction of datagrams lost, 0..1
  double burst = 1;        // mean length of a run of losses, datagrams (Gilbert model), 1..1000
  double reorder = 0;      // fraction of datagrams held back behind the next ones, 0..1
  double duplicate = 0;    // fraction sent twice, 0..1
  double delay_ms = 0;     // added one-way delay, 0..10000
  double jitter_ms = 0;    // uniform extra delay 0..jitter, 0..10000
  double rate_kbps = 0;    // bottleneck rate, UDP/IP headers included, 1..1e7; 0: none
  double tamper = 0;       // fraction of datagrams with one byte changed on the way (after sealing), 0..1
  uint64_t seed = 1;       // any
  bool none() const {
    return loss == 0 && reorder == 0 && duplicate == 0 && delay_ms == 0 && jitter_ms == 0 && rate_kbps == 0 &&
           tamper == 0;
  }
};
// kInvalidArgument unless every field is within its range above (NaN is not);
// Sender::Create applies it.
Status CheckImpairment(const Impairment& impairment);
// "loss=0.1,burst=3,reorder=0.05,dup=0.02,delay=40ms,jitter=20ms,rate=64kbit,tamper=0.01,seed=7"; every key optional.
Result<Impairment> ParseImpairment(const std::string& spec);

// A key file for SenderConfig::key / ReceiverConfig::key: exactly 32 bytes.
Result<std::vector<uint8_t>> ReadSealKey(const std::string& path);
// Writes a new random key (libsodium's randombytes) to `path` with file
// mode 0600; an existing file is never overwritten.
Status WriteNewSealKey(const std::string& path);

// What the receiver asked for since the last Sender::TakeRequest().
enum class Request { kNone = 0, kKnotRefresh = 1, kKeyframe = 2 };

// One record of the encoder's output (EncodedFrame::packet), in frame order.
struct OutgoingRecord {
  uint32_t frame = 0;
  const std::vector<uint8_t>* data = nullptr;  // empty: an in-between frame, not sent
  bool keyframe = false;                       // carries the stream header with it
};

struct SenderConfig {
  std::string host = "127.0.0.1";   // the receiver: an IPv4 or IPv6 address
  int port = 0;                     // 1..65535, required
  Impairment impairment;
  uint32_t stream_id = 0;           // 0: random
  double retransmit_s = 2.0;        // datagrams are kept this long for NACKs
  // A pre-shared key of 32 bytes: every datagram both ways is sealed with
  // ChaCha20-Poly1305 (43 bytes more each); empty: in the clear. The
  // receiver must have the same key. A datagram is taken only when it echoes
  // the session of the side that takes it, so the receiver shows nothing
  // before the sender has heard from it (one round trip: the receiver asks,
  // the sender sends again what it kept) and a capture of another session
  // replayed to it shows nothing at all.
  std::vector<uint8_t> key;
  int bundle = 1;                   // knot packets of up to this many records share a datagram, 1..16: fewer
                                    // headers (28 bytes of UDP/IP and about 20 of ours each) for up to
                                    // bundle - 1 packet intervals more latency
};

struct SenderStats {
  uint64_t datagrams = 0;           // sent, retransmissions and duplicates included, losses not
  uint64_t wire_bytes = 0;          // of those, UDP/IP headers included
  uint64_t impaired_lost = 0;       // dropped by the impairment
  uint64_t retransmitted = 0;
  uint64_t keyframe_requests = 0, refresh_requests = 0, nacks = 0;
  uint64_t dropped = 0;             // datagrams received that were not the receiver's feedback
  uint64_t rejected = 0;            // with a key: received datagrams that did not open (wrong key, changed, replayed,
                                    // or not echoing this session)
  uint64_t tampered = 0;            // datagrams the impairment changed
  std::vector<uint32_t> lost_frames;  // per media datagram the impairment lost, the newest frame handed over then
};

class Sender {
 public:
  static Result<std::unique_ptr<Sender>> Create(const SenderConfig& config, const StreamInfo& stream);
  virtual ~Sender() = default;
  // Queues the records of consecutive frames and sends what is due.
  virtual Status Send(const std::vector<OutgoingRecord>& records) = 0;
  // Serves the socket for `seconds`: feedback in, due datagrams out.
  virtual Status Service(double seconds) = 0;
  virtual Request TakeRequest() = 0;
  // The views the receiver last reported holding (Decoder::StoredViews),
  // when a report came since the last call: for Encoder::AcknowledgeViews.
  virtual bool TakeViews(std::vector<uint32_t>* views) = 0;
  // The most frames the receiver has said it put out (0 until it says):
  // against the frames sent, how far behind the link has left it.
  virtual uint32_t receiver_frames_out() const = 0;
  // Ends the stream after `frames` frames, then serves NACKs for up to `linger_s`.
  virtual Status Finish(uint32_t frames, double linger_s = 0.3) = 0;
  virtual uint32_t stream_id() const = 0;
  virtual const SenderStats& stats() const = 0;
};

struct ReceiverConfig {
  int port = 0;                     // to listen on; 0: any free port (see Receiver::port())
  double reorder_wait_s = 0.03;     // how long a missing frame is waited for once a later one came
  double fragment_wait_s = 0.12;    // how long a record with fragments missing, or a frame while datagrams
                                    // of a sequence gap are NACKed, is waited for: at first; then three
                                    // measured repair round trips and 30 ms, 60 ms..2 x this
  double request_interval_s = 0.2;  // a keyframe or refresh request is repeated this often while unanswered
  double report_interval_s = 0.5;   // the views held are reported this often, and whenever they change
  double idle_timeout_s = 3.0;      // the stream is over after this long without a datagram
  double first_timeout_s = 10.0;    // ... or without the first one
  std::vector<uint8_t> key;         // 32 bytes: only sealed datagrams under this key are taken (see SenderConfig)
  // Caps on what a stream can make the receiver hold; Receiver::Create
  // refuses values outside the ranges given.
  size_t max_buffered_bytes = size_t(64) << 20;  // of records being reassembled, 1 MB..1 GB
  uint32_t max_frames_ahead = 3000;              // of the next frame out, tracked at most, 30..100000 (each
                                                 // costs a slot of about 80 bytes from the start: 8 MB at most)
  DecoderConfig decoder;                         // the stream's decoder: picture size, knots, views, packets
};

struct ReceivedFrame {
  uint32_t index = 0;
  const Image* picture = nullptr;   // what the decoder shows for this frame
  const Decoder* decoder = nullptr;  // the decoder that made it (its knots, its view)
  bool concealed = false;           // its record was lost (or refused): the decoder held or in-betweened
  double latency_s = 0;             // from the sending of its record (or the one that told of it) to now
};

struct ReceiverStats {
  uint64_t datagrams = 0, bytes = 0;  // accepted, payload
  uint64_t dropped = 0;               // did not parse, another stream or sender, duplicates, too old
  uint64_t rejected = 0;              // with a key: did not open (wrong key, changed or cut, another session,
  uint64_t replayed = 0;              //   or replayed: authentic but seen before, counted in both)
  uint64_t unbound = 0;               // with a key: authentic but not echoing this receiver's session (the
                                      //   sender's first round trip, or another session replayed): not taken,
                                      //   answered with an empty feedback; not in rejected
  uint64_t duplicates = 0;
  uint64_t frames = 0, concealed = 0, decode_errors = 0;
  uint64_t keyframe_requests = 0, refresh_requests = 0, nacks = 0;
  uint64_t reordered = 0;             // datagrams that came after a later one
  std::vector<double> latencies_s;    // per output frame whose record was received
  double longest_freeze_s = 0;        // longest run of concealed frames, in stream time
  // The run ended by idle_timeout_s of silence after a stream began, not by
  // the sender's end: frames sent after the last one heard of are missing.
  bool ended_by_silence = false;
};

class Receiver {
 public:
  static Result<std::unique_ptr<Receiver>> Create(const ReceiverConfig& config);
  virtual ~Receiver() = default;
  virtual int port() const = 0;
  // Receives one stream until it ends (StreamEnd and every frame out, or
  // idle), calling `on_frame` for every frame in order; a non-ok status
  // from it stops the run. `stop`, when set, ends it early.
  using FrameSink = std::function<Status(const StreamInfo&, const ReceivedFrame&)>;
  virtual Status Run(const FrameSink& on_frame, const std::atomic<bool>* stop = nullptr) = 0;
  virtual const ReceiverStats& stats() const = 0;
};

}  // namespace knotcast::net

#endif  // KNOTCAST_NET_H_
