// The .kc container: round trip, the version check, the header's limits and
// truncated or hostile files, built by hand with the wire format's protobuf.
#include "knotcast/container.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>

#include "knot_coding.h"
#include "knotcast.pb.h"

namespace knotcast {
namespace {

namespace fs = std::filesystem;

class ContainerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/knotcast_container_XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    dir_ = tmpl;
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Path(const std::string& name) const { return (dir_ / name).string(); }

  fs::path dir_;
};

std::vector<uint8_t> ReadAll(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(f), {});
}

void WriteAll(const std::string& path, const std::vector<uint8_t>& data) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(data.data()), std::streamsize(data.size()));
}

void PutVarint(std::vector<uint8_t>* out, uint64_t v) {
  while (v >= 0x80) {
    out->push_back(static_cast<uint8_t>(v | 0x80));
    v >>= 7;
  }
  out->push_back(static_cast<uint8_t>(v));
}

// "KNCT", varint length, the header message: built here, not by the library.
std::vector<uint8_t> FileWithHeader(const wire::StreamHeader& h) {
  std::vector<uint8_t> out = {'K', 'N', 'C', 'T'};
  const std::string bytes = h.SerializeAsString();
  PutVarint(&out, bytes.size());
  out.insert(out.end(), bytes.begin(), bytes.end());
  return out;
}

// Hand-built files use version 2's framing (a varint length per packet)
// unless a test sets version 3.
wire::StreamHeader GoodHeader() {
  wire::StreamHeader h;
  h.set_version(2);
  h.set_width(240);
  h.set_height(176);
  h.set_fps_num(30);
  h.set_fps_den(1);
  h.set_frame_count(0);
  h.set_warp(0);
  return h;
}

StreamInfo Info(int w = 240, int h = 176) {
  StreamInfo s;
  s.width = w;
  s.height = h;
  s.fps_num = 30000;
  s.fps_den = 1001;
  return s;
}

// Reads every packet; the status of the first failure, or Ok with the packets.
Status ReadAllPackets(const std::string& path, std::vector<std::vector<uint8_t>>* packets) {
  auto r = ContainerReader::Open(path);
  if (!r.ok()) return r.status();
  std::vector<uint8_t> p;
  for (;;) {
    auto more = r.value()->Next(&p);
    if (!more.ok()) return more.status();
    if (!more.value()) return Status::Ok();
    packets->push_back(p);
  }
}

std::vector<std::vector<uint8_t>> SomePackets(std::mt19937& rng) {
  std::vector<std::vector<uint8_t>> packets;
  for (size_t size : {0, 1, 2, 127, 128, 129, 300, 16383, 16384, 20000, 3, 0, 5}) {
    std::vector<uint8_t> p(size);
    for (uint8_t& b : p) b = static_cast<uint8_t>(rng());
    packets.push_back(p);
  }
  return packets;
}

// What the writer must keep byte for byte in version 3: knot packets and
// refreshes (stored bare), packets that only look like them, and runs of
// empty records longer than one run record holds.
std::vector<std::vector<uint8_t>> VersionThreePackets(std::mt19937& rng) {
  auto wrapped = [](uint8_t tag, std::vector<uint8_t> payload) {
    std::vector<uint8_t> p = {tag};
    for (size_t v = payload.size(); ; v >>= 7) {
      p.push_back(static_cast<uint8_t>((v & 0x7F) | (v >= 0x80 ? 0x80 : 0)));
      if (v < 0x80) break;
    }
    p.insert(p.end(), payload.begin(), payload.end());
    return p;
  };
  std::vector<std::vector<uint8_t>> packets = SomePackets(rng);
  for (size_t size : {0, 1, 30, 127, 128, 300}) {
    std::vector<uint8_t> payload(size);
    for (uint8_t& b : payload) b = static_cast<uint8_t>(rng());
    packets.push_back(wrapped(0x12, payload));
    packets.insert(packets.end(), 2, {});
    packets.push_back(wrapped(0x1A, payload));
  }
  packets.push_back({0x12, 0x05, 1, 2});           // a length that does not match
  packets.push_back({0x12, 0x80, 0x00});           // a length in a longer varint than needed
  packets.push_back({0x1A});                       // a tag alone
  packets.insert(packets.end(), 70, {});           // more than two run records
  packets.push_back({0x0A, 0x01, 0x08});
  packets.insert(packets.end(), 31, {});           // exactly one
  return packets;
}

class ContainerVersionTest : public ContainerTest, public ::testing::WithParamInterface<uint32_t> {};

TEST_P(ContainerVersionTest, RoundTrip) {
  std::mt19937 rng(1);
  const auto packets = GetParam() >= 3 ? VersionThreePackets(rng) : SomePackets(rng);
  const std::string path = Path("a.kc");
  StreamInfo info = Info();
  info.version = GetParam();
  auto w = ContainerWriter::Create(path, info);
  ASSERT_TRUE(w.ok()) << w.status().message();
  uint64_t body = 0, plain = 0;
  RecordFraming framing(GetParam());
  for (const auto& p : packets) {
    ASSERT_TRUE(w.value()->Append(p).ok());
    body += framing.Add(p);
    plain += FramedPacketSize(p.size());
  }
  EXPECT_FALSE(fs::exists(path)) << "nothing is written before Finish()";
  ASSERT_TRUE(w.value()->Finish().ok());
  EXPECT_EQ(fs::file_size(path), w.value()->bytes());
  StreamInfo header = info;
  header.frame_count = static_cast<uint32_t>(packets.size());
  EXPECT_EQ(w.value()->bytes(), 4 + FramedPacketSize(EncodeStreamHeader(header).size()) + body)
      << "RecordFraming counts what the writer writes";
  if (GetParam() >= 3) {
    EXPECT_LT(body, plain - 100) << "bare knot packets and runs save bytes";
  }
  EXPECT_FALSE(fs::exists(path + ".part"));

  auto r = ContainerReader::Open(path);
  ASSERT_TRUE(r.ok()) << r.status().message();
  const StreamInfo& s = r.value()->stream();
  EXPECT_EQ(s.width, 240);
  EXPECT_EQ(s.height, 176);
  EXPECT_EQ(s.fps_num, 30000u);
  EXPECT_EQ(s.fps_den, 1001u);
  EXPECT_EQ(s.frame_count, packets.size());
  EXPECT_EQ(r.value()->file_bytes(), fs::file_size(path));
  std::vector<uint8_t> p;
  for (size_t i = 0; i < packets.size(); ++i) {
    auto more = r.value()->Next(&p);
    ASSERT_TRUE(more.ok()) << more.status().message();
    ASSERT_TRUE(more.value());
    EXPECT_EQ(p, packets[i]) << "packet " << i;
  }
  auto end = r.value()->Next(&p);
  ASSERT_TRUE(end.ok());
  EXPECT_FALSE(end.value());
}

// Version 6 reads the span of what looks like a knot packet: random payloads
// say random spans, whose empty records follow or not.
INSTANTIATE_TEST_SUITE_P(Versions, ContainerVersionTest, ::testing::Values(2u, 3u, 6u));

// A knot packet of `span` frames as the encoder wraps it (Packet{params}).
std::vector<uint8_t> KnotRecord(uint32_t span, uint32_t nominal, uint8_t tag = 0x12) {
  Motion m;
  m.span = span;
  m.steps.assign(40, IntPoint{});
  m.steps[3] = IntPoint{1, -2};
  m.steps[17] = IntPoint{0, 3};
  const std::vector<uint8_t> payload = EncodeMotion(m, 6, 0, nominal);
  std::vector<uint8_t> p(2 + payload.size());
  p[0] = tag, p[1] = static_cast<uint8_t>(payload.size());
  std::copy(payload.begin(), payload.end(), p.begin() + 2);
  return p;
}

TEST_F(ContainerTest, VersionSixKnotRecordsStandForTheirSpan) {
  // Knot packets of span 4 each followed by their three in-between frames
  // cost no run record; one cut short by a keyframe, one of another span
  // and one left open at the end come back the same.
  const std::vector<uint8_t> key = {0x0A, 0x01, 0x08};
  const std::vector<uint8_t> p4 = KnotRecord(4, 4), p1 = KnotRecord(1, 4), r4 = KnotRecord(4, 4, 0x1A);
  ASSERT_LT(p4.size(), 60u);
  std::vector<std::vector<uint8_t>> packets = {key};
  for (int i = 0; i < 5; ++i) packets.insert(packets.end(), {p4, {}, {}, {}});
  packets.insert(packets.end(), {p4, {}, key});  // cut short
  packets.insert(packets.end(), {p1, r4, {}, {}, {}, p4, {}});  // the last one left open
  auto write = [&](uint32_t version) {
    StreamInfo info = Info();
    info.version = version;
    info.packet_interval = version >= 6 ? 4 : 0;
    const std::string path = Path("v" + std::to_string(version) + ".kc");
    auto w = ContainerWriter::Create(path, info);
    EXPECT_TRUE(w.ok());
    RecordFraming framing(info);
    uint64_t body = 0;
    for (const auto& p : packets) {
      EXPECT_TRUE(w.value()->Append(p).ok());
      body += framing.Add(p);
    }
    EXPECT_TRUE(w.value()->Finish().ok());
    info.frame_count = static_cast<uint32_t>(packets.size());
    // RecordFraming counts what the writer writes, but for a span the file
    // ends inside: its packet goes whole (2 bytes more) with a run (1 byte).
    EXPECT_EQ(fs::file_size(path), 4 + FramedPacketSize(EncodeStreamHeader(info).size()) + body + (version >= 6 ? 3 : 0))
        << "version " << version;
    std::vector<std::vector<uint8_t>> back;
    EXPECT_TRUE(ReadAllPackets(path, &back).ok());
    EXPECT_EQ(back, packets) << "version " << version;
    return fs::file_size(path);
  };
  const uint64_t v5 = write(5), v6 = write(6);
  // Six run records saved (five whole spans and the refresh's); the span cut
  // short and the open one are written whole (2 bytes more each), and the
  // header holds the interval (2 bytes).
  EXPECT_EQ(v5 - v6, 6u - 2 * 2 - 2) << v5 << " against " << v6;

  // A knot record standing for more frames than the header has is refused.
  wire::StreamHeader h = GoodHeader();
  h.set_version(6);
  h.set_view_memory(16);
  h.set_packet_interval(4);
  h.set_frame_count(3);
  std::vector<uint8_t> file = FileWithHeader(h);
  PutVarint(&file, uint64_t(p4.size() - 2) << 2 | 1);
  file.insert(file.end(), p4.begin() + 2, p4.end());
  WriteAll(Path("bad.kc"), file);
  std::vector<std::vector<uint8_t>> back;
  const Status more = ReadAllPackets(Path("bad.kc"), &back);
  EXPECT_EQ(more.code(), StatusCode::kCorrupt);
  EXPECT_NE(more.message().find("more packets"), std::string::npos) << more.message();
  h.set_frame_count(4);
  file = FileWithHeader(h);
  PutVarint(&file, uint64_t(p4.size() - 2) << 2 | 1);
  file.insert(file.end(), p4.begin() + 2, p4.end());
  WriteAll(Path("good.kc"), file);
  back.clear();
  const Status good = ReadAllPackets(Path("good.kc"), &back);
  ASSERT_TRUE(good.ok()) << good.message();
  EXPECT_EQ(back.size(), 4u);
  // A packet interval beyond the longest span is refused in the header.
  h.set_packet_interval(kMaxSpan + 1);
  WriteAll(Path("bad.kc"), FileWithHeader(h));
  EXPECT_EQ(ContainerReader::Open(Path("bad.kc")).status().code(), StatusCode::kCorrupt);
}

TEST_F(ContainerTest, VersionThreeRecordsAreChecked) {
  // Hand-built version 3 records: a run of 0 or more than 31 empty records,
  // an empty whole packet, and runs beyond the header's frame count are
  // refused; a bare knot packet comes back wrapped.
  auto file_with = [&](uint32_t frames, std::vector<uint64_t> heads, std::vector<uint8_t> tail = {}) {
    wire::StreamHeader h = GoodHeader();
    h.set_version(3);
    h.set_frame_count(frames);
    std::vector<uint8_t> file = FileWithHeader(h);
    for (uint64_t v : heads) PutVarint(&file, v);
    file.insert(file.end(), tail.begin(), tail.end());
    return file;
  };
  std::vector<std::vector<uint8_t>> packets;
  WriteAll(Path("v3.kc"), file_with(4, {3 << 2 | 3, 2 << 2 | 1}, {7, 9}));
  ASSERT_TRUE(ReadAllPackets(Path("v3.kc"), &packets).ok());
  ASSERT_EQ(packets.size(), 4u);
  EXPECT_TRUE(packets[0].empty() && packets[1].empty() && packets[2].empty());
  EXPECT_EQ(packets[3], (std::vector<uint8_t>{0x12, 2, 7, 9}));
  for (const auto& bad : {file_with(0, {0 << 2 | 3}), file_with(0, {32 << 2 | 3}), file_with(0, {0 << 2 | 0}),
                          file_with(5, {4 << 2 | 3, 2 << 2 | 3}), file_with(2, {3 << 2 | 3})}) {
    WriteAll(Path("bad.kc"), bad);
    packets.clear();
    EXPECT_EQ(ReadAllPackets(Path("bad.kc"), &packets).code(), StatusCode::kCorrupt) << packets.size() << " read";
  }
}

TEST_F(ContainerTest, FramedPacketSize) {
  EXPECT_EQ(FramedPacketSize(0), 1u);
  EXPECT_EQ(FramedPacketSize(127), 128u);
  EXPECT_EQ(FramedPacketSize(128), 130u);
  EXPECT_EQ(FramedPacketSize(16383), 16385u);
  EXPECT_EQ(FramedPacketSize(16384), 16387u);
}

TEST_F(ContainerTest, WriterRefusesBadStreamsAndPaths) {
  EXPECT_FALSE(ContainerWriter::Create(Path("x.kc"), Info(0, 0)).ok());
  EXPECT_FALSE(ContainerWriter::Create(Path("x.kc"), Info(100000, 100000)).ok());
  auto w = ContainerWriter::Create(Path("no/such/dir/x.kc"), Info());
  ASSERT_TRUE(w.ok());
  ASSERT_TRUE(w.value()->Append({1, 2, 3}).ok());
  const Status st = w.value()->Finish();
  EXPECT_EQ(st.code(), StatusCode::kIoError);
  EXPECT_TRUE(fs::is_empty(dir_)) << "a failed write leaves nothing behind";
  EXPECT_FALSE(w.value()->Append(std::vector<uint8_t>(kMaxPacketBytes + 1)).ok());
}

TEST_F(ContainerTest, HeaderWrittenByHandIsRead) {
  // The test's own framing matches the library's, so the hand-built files
  // below differ from a valid one only where intended.
  wire::StreamHeader h = GoodHeader();
  h.set_frame_count(1);
  std::vector<uint8_t> file = FileWithHeader(h);
  PutVarint(&file, 3);
  file.insert(file.end(), {7, 8, 9});
  WriteAll(Path("h.kc"), file);
  std::vector<std::vector<uint8_t>> packets;
  ASSERT_TRUE(ReadAllPackets(Path("h.kc"), &packets).ok());
  ASSERT_EQ(packets.size(), 1u);
  EXPECT_EQ(packets[0], (std::vector<uint8_t>{7, 8, 9}));
}

TEST_F(ContainerTest, NewerVersionIsUnsupported) {
  wire::StreamHeader h = GoodHeader();
  h.set_version(kBitstreamVersion + 1);
  WriteAll(Path("v.kc"), FileWithHeader(h));
  auto r = ContainerReader::Open(Path("v.kc"));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kUnsupported) << r.status().message();
  h.set_version(1000000);
  WriteAll(Path("v.kc"), FileWithHeader(h));
  EXPECT_EQ(ContainerReader::Open(Path("v.kc")).status().code(), StatusCode::kUnsupported);
  // No version at all is not a stream this or any build wrote.
  h.set_version(0);
  WriteAll(Path("v.kc"), FileWithHeader(h));
  EXPECT_EQ(ContainerReader::Open(Path("v.kc")).status().code(), StatusCode::kCorrupt);
}

TEST_F(ContainerTest, AbsurdHeadersAreRefused) {
  struct Bad {
    uint32_t w, h, num, den, frames, warp;
  };
  const Bad cases[] = {{100000, 100000, 30, 1, 0, 0}, {0, 0, 30, 1, 0, 0},      {0, 176, 30, 1, 0, 0},
                       {240, 0, 30, 1, 0, 0},         {15, 176, 30, 1, 0, 0},   {240, 8193, 30, 1, 0, 0},
                       {0xFFFFFFFFu, 16, 30, 1, 0, 0}, {0x80000000u, 0x80000000u, 30, 1, 0, 0},
                       {240, 176, 0, 1, 0, 0},        {240, 176, 30, 0, 0, 0},  {240, 176, 2000000, 1, 0, 0},
                       {240, 176, 1, 1000000, 0, 0},  {240, 176, 30, 1, kMaxFrameCount + 1, 0},
                       {240, 176, 30, 1, 0, 2},       {240, 176, 30, 1, 0, 0xFFFFFFFFu}};  // warp 1 is the spline
  for (const Bad& b : cases) {
    wire::StreamHeader h = GoodHeader();
    h.set_width(b.w);
    h.set_height(b.h);
    h.set_fps_num(b.num);
    h.set_fps_den(b.den);
    h.set_frame_count(b.frames);
    h.set_warp(b.warp);
    WriteAll(Path("b.kc"), FileWithHeader(h));
    auto r = ContainerReader::Open(Path("b.kc"));
    EXPECT_FALSE(r.ok()) << b.w << "x" << b.h << " fps " << b.num << "/" << b.den << " frames " << b.frames
                         << " warp " << b.warp;
    if (!r.ok()) {
      EXPECT_TRUE(r.status().code() == StatusCode::kCorrupt || r.status().code() == StatusCode::kUnsupported);
    }
    // The same through the public header parser.
    const std::string bytes = h.SerializeAsString();
    EXPECT_FALSE(DecodeStreamHeader(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size()).ok());
  }
  // The limits themselves are fine.
  for (const auto& [w, h] : {std::pair{16u, 16u}, std::pair{8192u, 8192u}, std::pair{8192u, 16u}}) {
    wire::StreamHeader hd = GoodHeader();
    hd.set_width(w);
    hd.set_height(h);
    WriteAll(Path("ok.kc"), FileWithHeader(hd));
    EXPECT_TRUE(ContainerReader::Open(Path("ok.kc")).ok()) << w << "x" << h;
  }
}

TEST_F(ContainerTest, NotAKnotcastFile) {
  WriteAll(Path("e.kc"), {});
  EXPECT_EQ(ContainerReader::Open(Path("e.kc")).status().code(), StatusCode::kCorrupt);
  WriteAll(Path("m.kc"), {'K', 'N', 'C', 'X', 0});
  EXPECT_EQ(ContainerReader::Open(Path("m.kc")).status().code(), StatusCode::kCorrupt);
  WriteAll(Path("g.kc"), {'K', 'N', 'C', 'T', 5, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF});  // header does not parse
  EXPECT_EQ(ContainerReader::Open(Path("g.kc")).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(ContainerReader::Open(Path("missing.kc")).status().code(), StatusCode::kIoError);
}

TEST_F(ContainerTest, DirectoryIsRefused) {
  // A directory opens as a stream on Linux; it must be refused, not read.
  fs::create_directory(Path("d.kc"));
  auto r = ContainerReader::Open(Path("d.kc"));
  EXPECT_FALSE(r.ok());
}

TEST_F(ContainerTest, EveryTruncationIsRefused) {
  std::mt19937 rng(2);
  const std::string path = Path("t.kc");
  auto w = ContainerWriter::Create(path, Info());
  ASSERT_TRUE(w.ok());
  for (size_t size : {5, 0, 130, 1, 40}) {
    std::vector<uint8_t> p(size);
    for (uint8_t& b : p) b = static_cast<uint8_t>(rng());
    ASSERT_TRUE(w.value()->Append(p).ok());
  }
  ASSERT_TRUE(w.value()->Finish().ok());
  const std::vector<uint8_t> full = ReadAll(path);
  // The header records 5 frames, so any strict prefix, even one that ends
  // between packets, is short of frames and must be refused.
  for (size_t cut = 0; cut < full.size(); ++cut) {
    WriteAll(Path("cut.kc"), std::vector<uint8_t>(full.begin(), full.begin() + cut));
    std::vector<std::vector<uint8_t>> packets;
    const Status st = ReadAllPackets(Path("cut.kc"), &packets);
    EXPECT_FALSE(st.ok()) << "prefix of " << cut << " bytes read as " << packets.size() << " packets";
    EXPECT_LT(packets.size(), 5u);
  }
  // Extra bytes after the last packet are refused too.
  std::vector<uint8_t> longer = full;
  longer.push_back(0);
  WriteAll(Path("long.kc"), longer);
  std::vector<std::vector<uint8_t>> packets;
  EXPECT_FALSE(ReadAllPackets(Path("long.kc"), &packets).ok());
}

TEST_F(ContainerTest, LiveStreamTruncationEndsCleanlyOnlyBetweenPackets) {
  // frame_count 0 (live): a file cut between packets is a clean shorter
  // stream; cut inside a packet or its length it is refused.
  std::vector<uint8_t> file = FileWithHeader(GoodHeader());
  std::vector<size_t> boundaries = {file.size()};
  for (size_t size : {3, 200, 0, 9}) {
    PutVarint(&file, size);
    for (size_t i = 0; i < size; ++i) file.push_back(static_cast<uint8_t>(i * 7 + 1));
    boundaries.push_back(file.size());
  }
  const size_t header_end = boundaries[0];
  for (size_t cut = header_end; cut <= file.size(); ++cut) {
    WriteAll(Path("live.kc"), std::vector<uint8_t>(file.begin(), file.begin() + cut));
    std::vector<std::vector<uint8_t>> packets;
    const Status st = ReadAllPackets(Path("live.kc"), &packets);
    const auto at = std::find(boundaries.begin(), boundaries.end(), cut);
    if (at != boundaries.end()) {
      EXPECT_TRUE(st.ok()) << "cut at " << cut << ": " << st.message();
      EXPECT_EQ(packets.size(), size_t(at - boundaries.begin()));
    } else {
      EXPECT_FALSE(st.ok()) << "cut at " << cut << " inside a packet";
    }
  }
}

TEST_F(ContainerTest, HugePacketLengthsAreRefused) {
  for (uint64_t len : {uint64_t{1} << 31, uint64_t{kMaxPacketBytes} + 1, uint64_t{0xFFFFFFFFu}, uint64_t{1} << 32,
                       uint64_t{1} << 40}) {
    std::vector<uint8_t> file = FileWithHeader(GoodHeader());
    PutVarint(&file, len);
    file.insert(file.end(), 64, 0xAB);
    WriteAll(Path("big.kc"), file);
    std::vector<std::vector<uint8_t>> packets;
    const Status st = ReadAllPackets(Path("big.kc"), &packets);
    EXPECT_EQ(st.code(), StatusCode::kCorrupt) << "length " << len;
    EXPECT_TRUE(packets.empty());
  }
  // A varint that never ends.
  std::vector<uint8_t> file = FileWithHeader(GoodHeader());
  file.insert(file.end(), 12, 0xFF);
  WriteAll(Path("big.kc"), file);
  std::vector<std::vector<uint8_t>> packets;
  EXPECT_EQ(ReadAllPackets(Path("big.kc"), &packets).code(), StatusCode::kCorrupt);
  // A header length of 2^31.
  std::vector<uint8_t> head = {'K', 'N', 'C', 'T'};
  PutVarint(&head, uint64_t{1} << 31);
  head.insert(head.end(), 32, 0);
  WriteAll(Path("hl.kc"), head);
  EXPECT_EQ(ContainerReader::Open(Path("hl.kc")).status().code(), StatusCode::kCorrupt);
}

TEST_F(ContainerTest, ALiveFileIsHeldToTheFrameLimit) {
  // Found in review: with no frame count in the header, a whole record past
  // kMaxFrameCount frames was read, and from then on the limit's checks
  // wrapped and runs of empty records went on without end.
  wire::StreamHeader h = GoodHeader();
  h.set_version(3);
  h.set_frame_count(0);
  std::vector<uint8_t> file = FileWithHeader(h);
  const uint32_t kRun = 31;  // the longest run of empty records, one byte each
  for (uint32_t done = 0; done < kMaxFrameCount;) {
    const uint32_t run = std::min(kRun, kMaxFrameCount - done);
    PutVarint(&file, (uint64_t{run} << 2) | 3);
    done += run;
  }
  PutVarint(&file, (uint64_t{1} << 2) | 0);  // one whole record of one byte
  file.push_back(0x2a);
  for (int i = 0; i < 100; ++i) PutVarint(&file, (uint64_t{kRun} << 2) | 3);
  WriteAll(Path("live.kc"), file);
  auto reader = ContainerReader::Open(Path("live.kc"));
  ASSERT_TRUE(reader.ok()) << reader.status().message();
  std::vector<uint8_t> packet;
  uint64_t records = 0;
  Result<bool> more = true;
  while ((more = reader.value()->Next(&packet)).ok() && more.value()) ++records;
  EXPECT_EQ(more.status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(records, uint64_t{kMaxFrameCount});
}

TEST_F(ContainerTest, MorePacketsThanTheHeaderSays) {
  wire::StreamHeader h = GoodHeader();
  h.set_frame_count(1);
  std::vector<uint8_t> file = FileWithHeader(h);
  for (int i = 0; i < 2; ++i) {
    PutVarint(&file, 2);
    file.insert(file.end(), {1, 2});
  }
  WriteAll(Path("more.kc"), file);
  std::vector<std::vector<uint8_t>> packets;
  EXPECT_EQ(ReadAllPackets(Path("more.kc"), &packets).code(), StatusCode::kCorrupt);
  EXPECT_EQ(packets.size(), 1u);
}

TEST_F(ContainerTest, RandomGarbageAfterMagicNeverCrashes) {
  std::mt19937 rng(3);
  for (int trial = 0; trial < 2000; ++trial) {
    std::vector<uint8_t> file = {'K', 'N', 'C', 'T'};
    if (trial % 2) {
      wire::StreamHeader h = GoodHeader();
      h.set_version(trial % 4 == 1 ? 2 : 3);
      file = FileWithHeader(h);
    }
    const size_t n = rng() % 200;
    for (size_t i = 0; i < n; ++i) file.push_back(static_cast<uint8_t>(rng()));
    WriteAll(Path("r.kc"), file);
    std::vector<std::vector<uint8_t>> packets;
    (void)ReadAllPackets(Path("r.kc"), &packets);
    size_t total = 0;
    for (const auto& p : packets) total += p.size();
    // Version 3 puts two bytes of wrapper back on a bare packet of one byte
    // or more, and a byte holds at most 31 empty records.
    ASSERT_LE(total, 3 * file.size());
    ASSERT_LE(packets.size(), 31 * file.size());
  }
}

}  // namespace
}  // namespace knotcast
