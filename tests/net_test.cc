// Streaming over real UDP sockets on 127.0.0.1 (net/ and the program's
// sender and receiver paths): a synthetic clip sent in real time, with and
// without impairment, and hostile datagrams. Every test is bounded: the
// sender ends the stream, the receiver stops at its end or after seconds of
// silence.
#include "knotcast/net.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <limits>
#include <optional>
#include <random>
#include <thread>

#include "knotcast.pb.h"
#include "streaming.h"
#include "synthetic_clip.h"
#include "video_io.h"

namespace knotcast {
namespace {

namespace fs = std::filesystem;
using demo::SyntheticClip;

class NetTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/knotcast_net_XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    dir_ = tmpl;
    demo::ClipConfig c;
    c.frames = 90;  // 3 s at 30 fps
    c.shift_x = 3, c.shift_y = 2, c.rotation_deg = 1;
    clip_ = std::make_unique<SyntheticClip>(c);
    ASSERT_TRUE(clip_->WriteVideo(Path("clip.y4m")).ok());
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Path(const std::string& name) const { return (fs::path(dir_) / name).string(); }

  struct Run {
    demo::SendResult sent;
    demo::ReceiveResult received;
    demo::Agreement agreement;  // the received video against the decoded file of the same stream
  };
  // Streams the clip to a receiver on a free port; `during` runs beside
  // them once the receiver listens, with its port.
  Run Stream(const std::string& impair, const std::string& tag, const std::function<void(int)>& during = {},
             int bundle = 1, const std::vector<uint8_t>& sender_key = {},
             const std::vector<uint8_t>& receiver_key = {}) {
    Run run;
    demo::EncodeOptions o;
    o.kbps = 16;
    o.face = false;
    net::SenderConfig sc;
    sc.bundle = bundle;
    sc.key = sender_key;
    if (!impair.empty()) {
      auto imp = net::ParseImpairment(impair);
      EXPECT_TRUE(imp.ok()) << imp.status().message();
      if (imp.ok()) sc.impairment = imp.value();
    }
    std::atomic<int> port{0};
    std::atomic<bool> done{false};
    Result<demo::ReceiveResult> received = IoError("did not run");
    net::ReceiverConfig rc;
    rc.idle_timeout_s = 2;
    rc.first_timeout_s = 10;
    rc.key = receiver_key;
    if (frames_ahead_ > 0) rc.max_frames_ahead = frames_ahead_;
    std::thread receiver([&] {
      received = demo::ReceiveToFile(rc, Path(tag + ".y4m"), false, &port);
      done = true;
    });
    while (port.load() == 0 && !done.load()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    std::thread side;
    if (during && port.load() > 0) side = std::thread(during, port.load());
    sc.port = port.load();
    auto sent = demo::SendFile(Path("clip.y4m"), sc, o, Path(tag + ".kc"));
    receiver.join();
    if (side.joinable()) side.join();
    EXPECT_TRUE(sent.ok()) << sent.status().message();
    EXPECT_TRUE(received.ok()) << received.status().message();
    if (!sent.ok() || !received.ok()) return run;
    run.sent = sent.value();
    run.received = received.value();
    auto dec = demo::DecodeFile(Path(tag + ".kc"), Path(tag + "_file.y4m"));
    EXPECT_TRUE(dec.ok()) << dec.status().message();
    auto g = demo::CompareVideos(Path(tag + "_file.y4m"), Path(tag + ".y4m"));
    EXPECT_TRUE(g.ok());
    if (g.ok()) run.agreement = g.value();
    return run;
  }
  // A receiver made with `rc` runs, counting the frames it shows, while
  // `feed` sends to its port; both have ended when this returns.
  struct Listened {
    std::unique_ptr<net::Receiver> receiver;
    Status status;
    uint64_t frames = 0;
  };
  Listened Listen(const net::ReceiverConfig& rc, const std::function<void(int)>& feed) {
    Listened l;
    auto receiver = net::Receiver::Create(rc);
    EXPECT_TRUE(receiver.ok()) << receiver.status().message();
    if (!receiver.ok()) return l;
    l.receiver = std::move(receiver).value();
    std::thread t([&] {
      l.status = l.receiver->Run([&](const StreamInfo&, const net::ReceivedFrame&) { return ++l.frames, Status::Ok(); });
    });
    feed(l.receiver->port());
    t.join();
    return l;
  }
  // The clip sent live to `port` (sealed under `key` unless empty), kept as `kc`.
  Result<demo::SendResult> SendClip(int port, const std::vector<uint8_t>& key, const std::string& kc) {
    net::SenderConfig sc;
    sc.port = port;
    sc.key = key;
    demo::EncodeOptions o;
    o.face = false;
    return demo::SendFile(Path("clip.y4m"), sc, o, Path(kc));
  }
  // Mean SSIM of a received video against the clip.
  double Ssim(const std::string& tag) const {
    auto v = demo::VideoSource::Open(Path(tag + ".y4m"));
    EXPECT_TRUE(v.ok());
    if (!v.ok()) return 0;
    cv::Mat f;
    double sum = 0;
    int n = 0;
    while (v.value()->Read(&f) && n < clip_->frames()) sum += demo::Ssim(f, clip_->Frame(n++));
    return n ? sum / n : 0;
  }

  std::string dir_;
  std::unique_ptr<SyntheticClip> clip_;
  uint32_t frames_ahead_ = 0;  // Stream()'s receiver: max_frames_ahead when not 0
};

TEST_F(NetTest, LoopbackWithoutImpairmentEqualsTheFileDecode) {
  const Run r = Stream("", "clean");
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(r.received.net.concealed, 0u);
  EXPECT_EQ(r.agreement.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(r.agreement.equal, size_t(clip_->frames())) << "every frame equals knotcast decode of the same stream";
  EXPECT_EQ(r.received.net.dropped, 0u);
  EXPECT_EQ(r.sent.net.retransmitted, 0u) << "nothing was lost, nothing is resent";
  EXPECT_FALSE(r.received.net.ended_by_silence) << "the sender's end was heard";
  std::vector<double> lat = r.received.net.latencies_s;
  ASSERT_FALSE(lat.empty());
  std::sort(lat.begin(), lat.end());
  std::printf("latency p50 %.2f ms, max %.2f ms; %.2f kbit/s on the wire for %.2f of payload\n",
              1000 * lat[lat.size() / 2], 1000 * lat.back(), r.sent.wire_kbps, r.sent.encode.kbps());
}

TEST_F(NetTest, TheFrameWindowWrapsWithoutMixingFrames) {
  // The receiver keeps the frames it may still show in a ring of
  // max_frames_ahead + 1 slots. At the smallest window the 90 frames go
  // round it three times: a slot not freed when its frame went out would
  // give a later frame another frame's record or emptiness.
  frames_ahead_ = 30;
  const Run clean = Stream("", "window");
  const Run lossy = Stream("loss=0.1,reorder=0.1,dup=0.05,seed=3", "window_lossy");
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(clean.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(clean.agreement.equal, size_t(clip_->frames())) << "every frame equals the file decode";
  EXPECT_EQ(lossy.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_GT(lossy.sent.net.impaired_lost, 0u);
  EXPECT_GE(Ssim("window_lossy"), 0.95 * Ssim("window"));
}

TEST_F(NetTest, BundlingSharesDatagramsAndChangesNothing) {
  const Run single = Stream("", "single"), bundled = Stream("loss=0.05,seed=2", "bundled", {}, 3);
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(bundled.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(bundled.agreement.equal, size_t(clip_->frames())) << "lost bundles are resent whole";
  // The bundled run's losses are resent: those datagrams are the loss's, not the bundling's.
  const uint64_t bundled_first = bundled.sent.net.datagrams - bundled.sent.net.retransmitted;
  std::printf("datagrams %llu alone, %llu bundled by 3 (and %llu resent); %.2f against %.2f kbit/s on the wire\n",
              (unsigned long long)single.sent.net.datagrams, (unsigned long long)bundled_first,
              (unsigned long long)bundled.sent.net.retransmitted, single.sent.wire_kbps, bundled.sent.wire_kbps);
  EXPECT_LT(bundled_first, single.sent.net.datagrams * 2 / 3);
}

TEST_F(NetTest, RandomLossIsConcealedAndEveryFrameComesOut) {
  const Run clean = Stream("", "clean");
  const Run lossy = Stream("loss=0.1,seed=5", "lossy");
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(lossy.received.net.frames, uint32_t(clip_->frames())) << "the output never stops";
  EXPECT_GT(lossy.sent.net.impaired_lost, 0u);
  const double s_clean = Ssim("clean"), s_lossy = Ssim("lossy");
  std::printf("SSIM without loss %.4f, with 10 %% loss %.4f (%.1f %%); %llu lost, %llu concealed, %llu resent\n", s_clean,
              s_lossy, 100 * s_lossy / s_clean, (unsigned long long)lossy.sent.net.impaired_lost,
              (unsigned long long)lossy.received.net.concealed, (unsigned long long)lossy.sent.net.retransmitted);
  EXPECT_GE(s_lossy, 0.95 * s_clean);
}

TEST_F(NetTest, BurstLossNeverFreezesLongerThanASecond) {
  const Run r = Stream("loss=0.2,burst=3,seed=11", "burst");
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  std::printf("%llu lost, %llu concealed, longest freeze %.2f s, requests %llu keyframe %llu refresh\n",
              (unsigned long long)r.sent.net.impaired_lost, (unsigned long long)r.received.net.concealed,
              r.received.net.longest_freeze_s, (unsigned long long)r.received.net.keyframe_requests,
              (unsigned long long)r.received.net.refresh_requests);
  EXPECT_LE(r.received.net.longest_freeze_s, 1.0);
}

TEST_F(NetTest, ASlowLinkPassesEveryFrameWithoutLossOrRequests) {
  // A 32 kbit/s bottleneck under a 16 kbit/s stream: a keyframe's burst
  // passes a fragment at a time (a third of a second each). The receiver
  // gave a record up fragment_wait_s after its first fragment, so every
  // keyframe was lost, and the keyframes it asked for slowed the link more;
  // it now waits while nothing sent after the missing fragments has come.
  // The sender passes what the link still holds before it lingers.
  const Run r = Stream("rate=32kbit", "slow");
  ASSERT_FALSE(HasFailure());
  std::printf("%llu concealed, %llu keyframe and %llu refresh requests, %llu resent\n",
              (unsigned long long)r.received.net.concealed, (unsigned long long)r.received.net.keyframe_requests,
              (unsigned long long)r.received.net.refresh_requests, (unsigned long long)r.sent.net.retransmitted);
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(r.received.net.concealed, 0u);
  EXPECT_EQ(r.received.net.keyframe_requests, 0u);
  EXPECT_EQ(r.agreement.equal, size_t(clip_->frames())) << "every frame equals the file decode";
}

TEST_F(NetTest, ReorderingAndDuplicatesChangeNothing) {
  const Run r = Stream("reorder=0.1,dup=0.1,jitter=5ms,seed=3", "shuffled");
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_GT(r.received.net.duplicates, 0u);
  EXPECT_EQ(r.agreement.equal, uint32_t(clip_->frames())) << "reordered and doubled datagrams still give the file's frames";
}

// Sends `count` datagrams of each hostile kind to 127.0.0.1:port.
void Hostile(int port) {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return;
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(static_cast<uint16_t>(port));
  to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::mt19937 rng(9);
  for (int i = 0; i < 200; ++i) {
    std::vector<uint8_t> junk(1 + rng() % 1500);
    for (uint8_t& b : junk) b = uint8_t(rng());
    if (i % 2) {  // a datagram that parses: media of frame 0 with a stream header that does not read
      junk = {0x08, 0x01, 0x15, 0x01, 0x02, 0x03, 0x04, 0x1a, 0x04, 0x10, 0x00, 0x4a, 0x00};
    }
    sendto(fd, junk.data(), junk.size(), 0, reinterpret_cast<const sockaddr*>(&to), sizeof to);
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  close(fd);
}

// Garbage, then a second, well-formed knotcast sender with a stream of its
// own (a keyframe-like record with a stream header) to the same port.
void HostileAndRogue(int port) {
  Hostile(port);
  StreamInfo s;
  s.width = 64, s.height = 48;
  net::SenderConfig sc;
  sc.port = port;
  auto rogue = net::Sender::Create(sc, s);
  if (!rogue.ok()) return;
  std::vector<uint8_t> record(3000, 0x5a);
  for (uint32_t f = 0; f < 20; ++f) {
    (void)rogue.value()->Send({net::OutgoingRecord{f, &record, f % 5 == 0}});
    (void)rogue.value()->Service(0.01);
  }
}

TEST_F(NetTest, GarbageAndARogueSenderAreDroppedNotFatal) {
  const Run r = Stream("", "attacked", HostileAndRogue);
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(r.agreement.equal, uint32_t(clip_->frames())) << "the stream is untouched by what others send";
  std::printf("dropped %llu datagrams\n", (unsigned long long)r.received.net.dropped);
}

std::vector<uint8_t> Key(uint8_t fill) {
  std::vector<uint8_t> k(32);
  for (size_t i = 0; i < k.size(); ++i) k[i] = uint8_t(fill + 7 * i);
  return k;
}

TEST(NetRegressionTest, JunkAtThePortDoesNotHoldAReceiverWaitingForAStream) {
  // Every datagram restarted the wait for the first stream, so junk sent
  // now and then kept a receiver waiting for ever. Junk is sent every 20 ms
  // for up to 20 s; a receiver waiting 1 s for a stream must give up long
  // before, and say what it heard.
  net::ReceiverConfig rc;
  rc.first_timeout_s = 1;
  auto receiver = net::Receiver::Create(rc);
  ASSERT_TRUE(receiver.ok()) << receiver.status().message();
  std::atomic<bool> done{false};
  std::atomic<int> sent{0};
  std::thread junk([&, port = (*receiver)->port()] {
    const int fd = socket(AF_INET, SOCK_DGRAM, 0);
    sockaddr_in to{};
    to.sin_family = AF_INET;
    to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    to.sin_port = htons(static_cast<uint16_t>(port));
    const char bytes[] = "not a knotcast datagram";
    for (int i = 0; i < 1000 && !done.load(); ++i) {
      sendto(fd, bytes, sizeof bytes, 0, reinterpret_cast<const sockaddr*>(&to), sizeof to);
      ++sent;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    close(fd);
  });
  const Status st = (*receiver)->Run([](const StreamInfo&, const net::ReceivedFrame&) { return Status::Ok(); });
  const int sent_when_done = sent.load();
  done = true;
  junk.join();
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("no stream arrived"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("datagrams refused"), std::string::npos) << st.message();
  EXPECT_LT(sent_when_done, 1000) << "the receiver waited as long as junk came";
  EXPECT_EQ((*receiver)->stats().datagrams, 0u);
  EXPECT_GT((*receiver)->stats().dropped, 0u);
}

TEST_F(NetTest, SealedStreamEqualsTheFileDecode) {
  const Run r = Stream("", "sealed", {}, 1, Key(1), Key(1));
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_EQ(r.agreement.equal, size_t(clip_->frames()));
  EXPECT_EQ(r.received.net.rejected, 0u);
  EXPECT_EQ(r.sent.net.rejected, 0u) << "the receiver's feedback opens at the sender";
}

TEST_F(NetTest, TamperedAndReplayedDatagramsAreRejectedAndTheStreamGoesOn) {
  // 10 % of the sealed datagrams have a byte changed (enough to see some in a
  // 3 s clip), 20 % go out twice (the second copy is a replay of the same
  // bytes): every changed one and every replay is refused and counted, the
  // stream is whole.
  const Run r = Stream("tamper=0.1,dup=0.2,seed=5", "tampered", {}, 1, Key(2), Key(2));
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.received.net.frames, uint32_t(clip_->frames()));
  EXPECT_GT(r.sent.net.tampered, 0u);
  EXPECT_GT(r.received.net.replayed, 0u);
  // Every tampered datagram was rejected (a tampered replay counts once), and
  // nothing else was.
  EXPECT_GE(r.received.net.rejected, r.sent.net.tampered);
  EXPECT_GE(r.received.net.rejected, r.received.net.replayed);
  EXPECT_LE(r.received.net.rejected, r.sent.net.tampered + r.received.net.replayed);
  // A refused datagram is a lost one: resent when asked in time, concealed
  // when not (under a sanitizer build 77 of 90 frames were still equal).
  EXPECT_GE(r.agreement.equal, size_t(clip_->frames()) / 2) << "the stream goes on";
  std::printf("tampered %llu, replayed %llu, rejected %llu of %llu datagrams\n",
              (unsigned long long)r.sent.net.tampered, (unsigned long long)r.received.net.replayed,
              (unsigned long long)r.received.net.rejected, (unsigned long long)r.sent.net.datagrams);
}

TEST_F(NetTest, WithoutTheRightKeyNothingIsShown) {
  // A receiver with another key takes nothing of a sealed stream, and a
  // receiver with a key nothing of a stream in the clear.
  for (const auto& [sender_key, receiver_key] :
       {std::make_pair(Key(3), Key(4)), std::make_pair(std::vector<uint8_t>(), Key(4))}) {
    net::ReceiverConfig rc;
    rc.key = receiver_key;
    rc.first_timeout_s = 3;
    Result<demo::SendResult> sent = IoError("not sent");
    const Listened l = Listen(rc, [&](int port) { sent = SendClip(port, sender_key, "wrong.kc"); });
    ASSERT_TRUE(l.receiver);
    ASSERT_TRUE(sent.ok()) << sent.status().message();
    EXPECT_FALSE(l.status.ok()) << "no stream arrived";
    EXPECT_EQ(l.frames, 0u);
    EXPECT_EQ(l.receiver->stats().datagrams, 0u);
    // (It gives up 3 s after it began, the sender's last datagrams unheard.)
    EXPECT_GT(l.receiver->stats().rejected, 0u);
    EXPECT_LE(l.receiver->stats().rejected, sent->net.datagrams);
  }
}

// A man in the middle on 127.0.0.1: forwards both ways between a sender and
// the receiver at `receiver_port`, keeps a copy of everything the sender
// sent, and after every `replay_every`-th of them (0: never) sends the whole
// capture so far to the receiver again.
class Relay {
 public:
  // `inject`, when given, makes one datagram of its own from the sender's
  // first, sent to the receiver right after it (as from the sender).
  using Inject = std::function<std::vector<uint8_t>(const std::vector<uint8_t>& first)>;
  Relay(int receiver_port, int replay_every, Inject inject = nullptr)
      : replay_every_(replay_every), inject_(std::move(inject)) {
    fd_ = socket(AF_INET, SOCK_DGRAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    bind(fd_, reinterpret_cast<const sockaddr*>(&a), sizeof a);
    socklen_t n = sizeof a;
    getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &n);
    port_ = ntohs(a.sin_port);
    receiver_ = a;
    receiver_.sin_port = htons(uint16_t(receiver_port));
    thread_ = std::thread([this] { Run(); });
  }
  ~Relay() {
    stop_ = true;
    thread_.join();
    close(fd_);
  }
  int port() const { return port_; }
  size_t replays() const { return replays_; }
  const std::vector<std::vector<uint8_t>>& capture() const { return capture_; }  // after the stream

 private:
  void Run() {
    std::vector<uint8_t> buf(65536);
    sockaddr_in sender{};
    bool have_sender = false;
    while (!stop_) {
      pollfd p{fd_, POLLIN, 0};
      if (poll(&p, 1, 20) <= 0) continue;
      sockaddr_in from{};
      socklen_t n = sizeof from;
      const ssize_t got = recvfrom(fd_, buf.data(), buf.size(), 0, reinterpret_cast<sockaddr*>(&from), &n);
      if (got < 0) continue;
      if (from.sin_port == receiver_.sin_port) {  // feedback
        if (have_sender) sendto(fd_, buf.data(), size_t(got), 0, reinterpret_cast<const sockaddr*>(&sender), sizeof sender);
        continue;
      }
      sender = from, have_sender = true;
      capture_.emplace_back(buf.begin(), buf.begin() + got);
      sendto(fd_, buf.data(), size_t(got), 0, reinterpret_cast<const sockaddr*>(&receiver_), sizeof receiver_);
      if (inject_ && capture_.size() == 1) {
        const std::vector<uint8_t> extra = inject_(capture_.front());
        sendto(fd_, extra.data(), extra.size(), 0, reinterpret_cast<const sockaddr*>(&receiver_), sizeof receiver_);
      }
      if (replay_every_ > 0 && capture_.size() % size_t(replay_every_) == 0)
        for (const auto& c : capture_) {
          sendto(fd_, c.data(), c.size(), 0, reinterpret_cast<const sockaddr*>(&receiver_), sizeof receiver_);
          ++replays_;
        }
    }
  }
  int fd_ = -1, port_ = 0, replay_every_ = 0;
  Inject inject_;
  sockaddr_in receiver_{};
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::vector<std::vector<uint8_t>> capture_;
  size_t replays_ = 0;
};

TEST_F(NetTest, AReplayedCaptureIsRejectedLiveAndShowsNothingToAFreshReceiver) {
  // A sealed stream through a relay that replays its whole capture so far
  // after every 8th datagram: the stream is whole, every replay refused.
  net::ReceiverConfig rc;
  rc.key = Key(5);
  std::optional<Relay> relay;  // lives until the receiver has ended
  Result<demo::SendResult> sent = IoError("not sent");
  const Listened l = Listen(rc, [&](int port) {
    relay.emplace(port, 8);
    sent = SendClip(relay->port(), Key(5), "relayed.kc");
  });
  ASSERT_TRUE(l.receiver);
  ASSERT_TRUE(sent.ok()) << sent.status().message();
  ASSERT_TRUE(l.status.ok()) << l.status.message();
  const size_t replays = relay->replays();
  const std::vector<std::vector<uint8_t>> capture = relay->capture();
  relay.reset();
  const net::ReceiverStats& live = l.receiver->stats();
  EXPECT_EQ(l.frames, uint64_t(clip_->frames()));
  EXPECT_GE(replays, 40u);
  // Each replayed datagram was refused as seen before, or (sent before the
  // sender heard from the receiver) not taken as not echoing its session.
  EXPECT_GE(live.replayed + live.unbound, replays);
  EXPECT_LE(live.datagrams, capture.size());
  std::printf("live: %zu replayed datagrams; %llu refused as replays, %llu unbound, %llu taken of %zu sent\n", replays,
              (unsigned long long)live.replayed, (unsigned long long)live.unbound,
              (unsigned long long)live.datagrams, capture.size());

  // The whole capture, to a receiver started afterwards with the same key:
  // every datagram is authentic, none echoes its session, nothing is shown.
  net::ReceiverConfig fresh_config;
  fresh_config.key = Key(5);
  fresh_config.first_timeout_s = 2;
  const Listened fresh = Listen(fresh_config, [&](int port) {
    const int fd = socket(AF_INET, SOCK_DGRAM, 0);
    sockaddr_in to{};
    to.sin_family = AF_INET;
    to.sin_port = htons(uint16_t(port));
    to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    for (const auto& c : capture) {
      sendto(fd, c.data(), c.size(), 0, reinterpret_cast<const sockaddr*>(&to), sizeof to);
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    close(fd);
  });
  ASSERT_TRUE(fresh.receiver);
  EXPECT_FALSE(fresh.status.ok()) << "no stream arrived";
  EXPECT_EQ(fresh.frames, 0u);
  EXPECT_EQ(fresh.receiver->stats().datagrams, 0u);
  EXPECT_EQ(fresh.receiver->stats().unbound, capture.size()) << "each authentic, none for this session";
}

TEST(NetRegressionTest, ASenderBehindItsFrameRateStillAnswersTheReceiver) {
  // Found when the suite ran under AddressSanitizer on a busy machine: a
  // live sender behind its frame rate calls Service(0) after each frame, and
  // Service returned before reading its socket, so NACKs and requests were
  // read only at the end of the stream: one loss, and the receiver was never
  // put right again (5 of 90 frames equal). Now every Service reads what has
  // arrived first.
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in me{};
  me.sin_family = AF_INET;
  me.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(bind(fd, reinterpret_cast<const sockaddr*>(&me), sizeof me), 0);
  socklen_t n = sizeof me;
  getsockname(fd, reinterpret_cast<sockaddr*>(&me), &n);
  StreamInfo s;
  s.width = 64, s.height = 48;
  net::SenderConfig sc;
  sc.port = ntohs(me.sin_port);
  sc.stream_id = 77;
  auto sender = net::Sender::Create(sc, s);
  ASSERT_TRUE(sender.ok());
  std::vector<uint8_t> record(100, 1);
  ASSERT_TRUE(sender.value()->Send({net::OutgoingRecord{0, &record, true}}).ok());
  // The datagram tells where the sender is; a keyframe request goes back.
  std::vector<uint8_t> buf(2048);
  sockaddr_in from{};
  socklen_t fn = sizeof from;
  pollfd p{fd, POLLIN, 0};
  ASSERT_EQ(poll(&p, 1, 2000), 1);
  ASSERT_GT(recvfrom(fd, buf.data(), buf.size(), 0, reinterpret_cast<sockaddr*>(&from), &fn), 0);
  wire::Datagram d;
  d.set_net_version(net::kNetVersion);
  d.set_stream_id(77);
  d.mutable_feedback()->set_request(2);
  const std::string bytes = d.SerializeAsString();
  ASSERT_EQ(sendto(fd, bytes.data(), bytes.size(), 0, reinterpret_cast<const sockaddr*>(&from), fn),
            ssize_t(bytes.size()));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));  // it has arrived
  ASSERT_TRUE(sender.value()->Service(0).ok());
  EXPECT_EQ(sender.value()->TakeRequest(), net::Request::kKeyframe) << "read with no time to wait";
  EXPECT_EQ(sender.value()->stats().keyframe_requests, 1u);
  close(fd);
}

// A receiver with a 1 s idle timeout, and a sender of `stream` that sends
// five frames of 100 bytes and stops without Finish(), straight or through
// a relay that injects `inject` after its first datagram. The frames the
// receiver gave out, and the seconds until it ended.
struct FiveFrames {
  uint64_t frames = 0;
  double seconds = 0;
};
FiveFrames FiveFramesThenSilence(const StreamInfo& stream, Relay::Inject inject = nullptr) {
  FiveFrames out;
  net::ReceiverConfig rc;
  rc.idle_timeout_s = 1;
  auto receiver = net::Receiver::Create(rc);
  EXPECT_TRUE(receiver.ok());
  if (!receiver.ok()) return out;
  Status st;
  const auto t0 = std::chrono::steady_clock::now();
  std::thread t([&] {
    st = receiver.value()->Run([&](const StreamInfo&, const net::ReceivedFrame&) { return ++out.frames, Status::Ok(); });
  });
  std::optional<Relay> relay;
  if (inject) relay.emplace(receiver.value()->port(), 0, std::move(inject));
  net::SenderConfig sc;
  sc.port = relay ? relay->port() : receiver.value()->port();
  auto sender = net::Sender::Create(sc, stream);
  EXPECT_TRUE(sender.ok());
  std::vector<uint8_t> record(100, 0x5a);
  for (uint32_t f = 0; f < 5 && sender.ok(); ++f) {
    EXPECT_TRUE(sender.value()->Send({net::OutgoingRecord{f, &record, f == 0}}).ok());
    EXPECT_TRUE(sender.value()->Service(0.02).ok());
  }
  t.join();  // no Finish(): the sender just stops
  EXPECT_TRUE(st.ok()) << st.message();
  // (An injected end, when there is one, ends the run instead.)
  if (!relay) {
    EXPECT_TRUE(receiver.value()->stats().ended_by_silence) << "the end was never sent";
  }
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

TEST(NetRegressionTest, ASilentSenderPromisingMillionsOfFramesIsNotConcealedForever) {
  // Found by reading the receiver after fuzzing: a stream header may claim
  // up to 10^8 frames; when its sender went silent after a few, the receiver
  // concealed every promised frame (hours of output). Now at most 10 s of
  // the promised tail is concealed.
  StreamInfo s;
  s.width = 64, s.height = 48, s.fps_num = 30, s.fps_den = 1;
  s.frame_count = 10000000;
  const FiveFrames r = FiveFramesThenSilence(s);
  EXPECT_LE(r.frames, 5u + 300u) << "at most 10 s at 30 fps of the promised tail";
  EXPECT_LT(r.seconds, 30.0);
}

TEST(NetRegressionTest, AStreamEndPromisingMillionsOfFramesIsNotConcealedAtOnce) {
  // Found in review: a stream's end datagram may name up to 10^8 frames, and
  // the receiver concealed every frame up to it at once (hundreds of GB of
  // output from one datagram of a live stream). Now at most 10 s beyond the
  // frames heard of.
  StreamInfo s;
  s.width = 64, s.height = 48, s.fps_num = 30, s.fps_den = 1;  // live: no frame count
  const FiveFrames r = FiveFramesThenSilence(s, [](const std::vector<uint8_t>& first) {
    wire::Datagram d;
    EXPECT_TRUE(d.ParseFromArray(first.data(), int(first.size())));
    wire::Datagram end;
    end.set_net_version(d.net_version());
    end.set_stream_id(d.stream_id());
    end.mutable_end()->set_frames(100000000);
    const std::string bytes = end.SerializeAsString();
    return std::vector<uint8_t>(bytes.begin(), bytes.end());
  });
  EXPECT_GE(r.frames, 1u);
  EXPECT_LE(r.frames, 1u + 300u) << "at most 10 s at 30 fps beyond the frames heard of";
  EXPECT_LT(r.seconds, 30.0);
}

TEST(NetConfigTest, ImpairmentSpecsAreChecked) {
  auto good = net::ParseImpairment("loss=0.1,burst=3,reorder=0.05,dup=0.02,delay=40ms,jitter=20ms,rate=64kbit,seed=7");
  ASSERT_TRUE(good.ok()) << good.status().message();
  EXPECT_DOUBLE_EQ(good->loss, 0.1);
  EXPECT_DOUBLE_EQ(good->burst, 3);
  EXPECT_DOUBLE_EQ(good->delay_ms, 40);
  EXPECT_DOUBLE_EQ(good->rate_kbps, 64);
  EXPECT_EQ(good->seed, 7u);
  EXPECT_TRUE(net::ParseImpairment("").ok());
  EXPECT_DOUBLE_EQ(net::ParseImpairment("rate=1.5mbit")->rate_kbps, 1500);
  for (const char* bad : {"loss=2", "loss=x", "burst=0.5", "delay=-1ms", "rate=0", "colour=3", "loss", "seed=1.5",
                          // only plain decimals (strtod took these)
                          "loss=0x0", "delay=1e1ms", "rate= 64kbit", "seed=inf", "burst=+2", "jitter=.ms"})
    EXPECT_FALSE(net::ParseImpairment(bad).ok()) << bad;
}

TEST(NetConfigTest, EveryImpairmentFieldIsChecked) {
  // Only tamper used to be checked: a NaN delay made a sender that sent nothing.
  StreamInfo s;
  s.width = 64, s.height = 48;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<std::pair<const char*, std::function<void(net::Impairment*)>>> bad = {
      {"loss -0.1", [](net::Impairment* i) { i->loss = -0.1; }},
      {"loss 1.1", [](net::Impairment* i) { i->loss = 1.1; }},
      {"loss NaN", [&](net::Impairment* i) { i->loss = nan; }},
      {"burst 0.5", [](net::Impairment* i) { i->burst = 0.5; }},
      {"burst 1001", [](net::Impairment* i) { i->burst = 1001; }},
      {"burst NaN", [&](net::Impairment* i) { i->burst = nan; }},
      {"reorder -0.1", [](net::Impairment* i) { i->reorder = -0.1; }},
      {"reorder 1.1", [](net::Impairment* i) { i->reorder = 1.1; }},
      {"reorder NaN", [&](net::Impairment* i) { i->reorder = nan; }},
      {"duplicate -0.1", [](net::Impairment* i) { i->duplicate = -0.1; }},
      {"duplicate 1.1", [](net::Impairment* i) { i->duplicate = 1.1; }},
      {"duplicate NaN", [&](net::Impairment* i) { i->duplicate = nan; }},
      {"delay_ms -1", [](net::Impairment* i) { i->delay_ms = -1; }},
      {"delay_ms 10001", [](net::Impairment* i) { i->delay_ms = 10001; }},
      {"delay_ms NaN", [&](net::Impairment* i) { i->delay_ms = nan; }},
      {"jitter_ms -1", [](net::Impairment* i) { i->jitter_ms = -1; }},
      {"jitter_ms 10001", [](net::Impairment* i) { i->jitter_ms = 10001; }},
      {"jitter_ms NaN", [&](net::Impairment* i) { i->jitter_ms = nan; }},
      {"rate_kbps -1", [](net::Impairment* i) { i->rate_kbps = -1; }},
      {"rate_kbps 0.5", [](net::Impairment* i) { i->rate_kbps = 0.5; }},
      {"rate_kbps 1e8", [](net::Impairment* i) { i->rate_kbps = 1e8; }},
      {"rate_kbps NaN", [&](net::Impairment* i) { i->rate_kbps = nan; }},
      {"tamper -0.1", [](net::Impairment* i) { i->tamper = -0.1; }},
      {"tamper NaN", [&](net::Impairment* i) { i->tamper = nan; }},
  };
  for (const auto& [name, spoil] : bad) {
    net::SenderConfig sc;
    sc.port = 9;  // discard: nothing listens
    spoil(&sc.impairment);
    EXPECT_EQ(net::CheckImpairment(sc.impairment).code(), StatusCode::kInvalidArgument) << name;
    auto sender = net::Sender::Create(sc, s);
    EXPECT_FALSE(sender.ok()) << name;
    if (!sender.ok()) {
      EXPECT_EQ(sender.status().code(), StatusCode::kInvalidArgument) << name;
    }
  }
  // The ends of the ranges are taken.
  net::SenderConfig edge;
  edge.port = 9;
  edge.impairment = net::Impairment{1, 1000, 1, 1, 10000, 10000, 1e7, 1, ~uint64_t{0}};
  EXPECT_TRUE(net::CheckImpairment(edge.impairment).ok());
  EXPECT_TRUE(net::Sender::Create(edge, s).ok());
  edge.impairment = net::Impairment{0, 1, 0, 0, 0, 0, 1, 0, 0};
  EXPECT_TRUE(net::CheckImpairment(edge.impairment).ok());
  EXPECT_TRUE(net::Sender::Create(edge, s).ok());
  EXPECT_TRUE(net::CheckImpairment(net::Impairment{}).ok());
}

TEST(NetConfigTest, ImpairedLossMatchesItsRate) {
  // The Gilbert model's long-run loss is the rate asked for, bursts included.
  for (double burst : {1.0, 3.0}) {
    net::SenderConfig sc;
    StreamInfo s;
    s.width = 64, s.height = 48;
    sc.port = 9;  // discard: nothing listens, the datagrams only count
    sc.impairment.loss = 0.2, sc.impairment.burst = burst;
    auto sender = net::Sender::Create(sc, s);
    ASSERT_TRUE(sender.ok()) << sender.status().message();
    std::vector<uint8_t> small(40, 7);
    for (uint32_t f = 0; f < 4000; ++f) ASSERT_TRUE(sender.value()->Send({net::OutgoingRecord{f, &small, false}}).ok());
    const auto& st = sender.value()->stats();
    const double loss = double(st.impaired_lost) / 4000;
    EXPECT_NEAR(loss, 0.2, 0.03) << "burst " << burst;
  }
}

TEST(NetConfigTest, BadSettingsAreRefused) {
  StreamInfo s;
  s.width = 64, s.height = 48;
  net::SenderConfig sc;
  sc.port = 0;
  EXPECT_FALSE(net::Sender::Create(sc, s).ok()) << "no port";
  sc.port = 5000, sc.host = "not-an-address";
  EXPECT_FALSE(net::Sender::Create(sc, s).ok());
  net::ReceiverConfig rc;
  rc.reorder_wait_s = -1;
  EXPECT_FALSE(net::Receiver::Create(rc).ok());
  // Caps: configurable within their hard limits only.
  for (size_t bytes : {size_t(1000), size_t(2) << 30}) {
    net::ReceiverConfig c;
    c.max_buffered_bytes = bytes;
    EXPECT_FALSE(net::Receiver::Create(c).ok()) << bytes;
  }
  for (uint32_t ahead : {0u, 29u, 100001u}) {
    net::ReceiverConfig c;
    c.max_frames_ahead = ahead;
    EXPECT_FALSE(net::Receiver::Create(c).ok()) << ahead;
  }
  net::ReceiverConfig bad_decoder;
  bad_decoder.decoder.max_knots = kMaxKnots + 1;
  EXPECT_FALSE(net::Receiver::Create(bad_decoder).ok());
  net::ReceiverConfig small;
  small.max_buffered_bytes = size_t(1) << 20, small.max_frames_ahead = 30, small.decoder.max_width = 320;
  EXPECT_TRUE(net::Receiver::Create(small).ok());
}

TEST_F(NetTest, AReceiverRefusesAStreamLargerThanItsDecoderTakes) {
  // The clip is 240 px wide; a receiver whose decoder takes at most 32 px
  // never locks onto it and shows nothing.
  net::ReceiverConfig rc;
  rc.decoder.max_width = 32;
  rc.first_timeout_s = 2;
  Result<demo::SendResult> sent = IoError("not sent");
  const Listened l = Listen(rc, [&](int port) { sent = SendClip(port, {}, "large.kc"); });
  ASSERT_TRUE(l.receiver);
  ASSERT_TRUE(sent.ok()) << sent.status().message();
  EXPECT_FALSE(l.status.ok());
  EXPECT_EQ(l.frames, 0u);
  EXPECT_EQ(l.receiver->stats().datagrams, 0u);
}

TEST(RateFollowerTest, TheTargetFallsWhileTheReceiverIsBehindAndComesBack) {
  // 30 fps, 0.5 s held back anyway; 8 kbit/s asked. Time is given, not read.
  using Clock = demo::RateFollower::Clock;
  demo::RateFollower f(8, 30, 0.5);
  const Clock::time_point t0{};
  auto at = [&](double s) { return t0 + std::chrono::microseconds(int64_t(s * 1e6)); };
  uint32_t sent = 0;
  auto send = [&](int frames, size_t bytes) {
    for (int i = 0; i < frames; ++i, ++sent) f.Sent(bytes);
  };
  send(30, 30);
  EXPECT_FALSE(f.Update(sent, 0, at(1)).has_value()) << "nothing heard yet";
  // Keeping up (a third of a second behind): nothing changes.
  for (int s = 1; s <= 10; ++s) {
    send(30, 30);
    EXPECT_FALSE(f.Update(sent, sent - 10, at(1 + s)).has_value()) << s;
  }
  // Falling behind: 3 s of frames out of 10 s sent. Not for a moment (a
  // burst of loss): behind for 1.5 s, then down by a quarter, then no sooner
  // than 1.5 s after, and no lower than 1 kbit/s.
  const uint32_t stuck = sent - 90;
  EXPECT_FALSE(f.Update(sent, stuck, at(11.5)).has_value()) << "behind only since now";
  EXPECT_FALSE(f.Update(sent, sent - 10, at(11.8)).has_value()) << "caught up again";
  EXPECT_FALSE(f.Update(sent, stuck, at(12)).has_value()) << "behind again only since now";
  const auto down = f.Update(sent, stuck, at(13.5));
  ASSERT_TRUE(down.has_value());
  EXPECT_LE(*down, 6.0);
  EXPECT_FALSE(f.Update(sent, stuck, at(14)).has_value()) << "the queue needs time to drain";
  double lowest = *down;
  for (int s = 15; s < 40; ++s)
    if (auto k = f.Update(sent, stuck, at(s))) {
      EXPECT_LT(*k, lowest);
      lowest = *k;
    }
  EXPECT_DOUBLE_EQ(lowest, 1.0) << "an eighth of 8 kbit/s, and 1 kbit/s";
  EXPECT_DOUBLE_EQ(f.lowest(), 1.0);
  // Caught up: after 3 s calm it rises by a tenth at most every 3 s, up to 8.
  double now_kbps = lowest, t = 40;
  for (int i = 0; i < 200 && now_kbps < 8; ++i, t += 1) {
    send(30, 30);
    if (auto k = f.Update(sent, sent - 5, at(t))) {
      EXPECT_LE(*k, std::min(8.0, 1.1 * now_kbps + 1e-9));
      EXPECT_GT(*k, now_kbps);
      now_kbps = *k;
    }
  }
  EXPECT_DOUBLE_EQ(now_kbps, 8.0);
  EXPECT_FALSE(f.Update(sent, sent - 5, at(t + 10)).has_value()) << "never above the target asked for";
}

TEST(RateFollowerTest, TheLinksDeliveredRateBoundsTheFall) {
  // 267 bytes a frame at 30 fps (64 kbit/s) against a receiver that puts
  // out 10 frames a second (21.4 kbit/s of them): the fall goes at once to
  // 0.8 of what came through (17.1), not a quarter (48).
  using Clock = demo::RateFollower::Clock;
  demo::RateFollower f(64, 30, 0.5);
  const Clock::time_point t0{};
  uint32_t sent = 0, out = 1;
  std::optional<double> k;
  for (int s = 1; s <= 8 && !k; ++s) {
    for (int i = 0; i < 30; ++i, ++sent) f.Sent(267);
    out += 10;
    k = f.Update(sent, out, t0 + std::chrono::seconds(s));
  }
  ASSERT_TRUE(k.has_value());
  EXPECT_NEAR(*k, 0.8 * 8 * 267 * 10 / 1000.0, 0.1);
}

}  // namespace
}  // namespace knotcast
