// libFuzzer target: datagrams into the receiver, the way they arrive from
// the network: reassembly of fragments, ordering, loss and gap handling, the
// stream lock, feedback, and the decoder behind it. The input is a sequence
// of datagrams, each [flags][length, 2 bytes little-endian][bytes]: flags'
// low 2 bits pick one of four sender ports on 127.0.0.1, its top bit asks
// for a flush after it (as at the end of a stream).
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "datagram_feed.h"
#include "knotcast/container.h"
#include "udp_port.h"

#ifndef KNOTCAST_FUZZ_SEED_KC
#error "KNOTCAST_FUZZ_SEED_KC must name the seed stream"
#endif

namespace {

using knotcast::net::DatagramFeed;

void Append(std::vector<uint8_t>* out, const std::vector<uint8_t>& d, bool flush) {
  out->push_back(uint8_t(flush ? 0x80 : 0));
  out->push_back(uint8_t(d.size() & 0xff));
  out->push_back(uint8_t(d.size() >> 8));
  out->insert(out->end(), d.begin(), d.end());
}

// KNOTCAST_FUZZ_WRITE_CORPUS=DIR: what a real Sender sends for the seed
// stream, captured on a socket, as inputs (all of it, and every other
// datagram); then stop. How fuzz/corpus/datagram_fuzzer was made.
void WriteCorpus(const char* dir) {
  const char* path = std::getenv("KNOTCAST_FUZZ_STREAM");
  auto reader = knotcast::ContainerReader::Open(path ? path : KNOTCAST_FUZZ_SEED_KC);
  auto capture = knotcast::net::UdpPort::Open(0);
  if (!reader.ok() || !capture.ok()) std::abort();
  knotcast::net::SenderConfig sc;
  sc.port = capture.value()->local_port();
  sc.stream_id = 7;
  auto sender = knotcast::net::Sender::Create(sc, reader.value()->stream());
  if (!sender.ok()) std::abort();
  std::vector<std::vector<uint8_t>> records;
  std::vector<uint8_t> p;
  while (true) {
    auto more = reader.value()->Next(&p);
    if (!more.ok() || !more.value()) break;
    records.push_back(p);
  }
  for (uint32_t f = 0; f < records.size(); ++f) {
    const bool key = f == 0 || records[f].size() > 200;
    if (!sender.value()->Send({{f, &records[f], key}}).ok()) std::abort();
    (void)sender.value()->Service(0.001);
  }
  (void)sender.value()->Finish(uint32_t(records.size()), 0.01);
  std::vector<std::vector<uint8_t>> got;
  while (auto d = capture.value()->Receive(std::chrono::milliseconds(100))) got.push_back(d->bytes);
  std::vector<uint8_t> all, half;
  for (size_t i = 0; i < got.size(); ++i) {
    Append(&all, got[i], i + 1 == got.size());
    if (i % 2 == 0 || i + 1 == got.size()) Append(&half, got[i], i + 1 == got.size());
  }
  for (const auto& [name, bytes] : {std::make_pair("all", all), std::make_pair("every-other", half)}) {
    std::FILE* f = std::fopen((std::string(dir) + "/sender-" + name).c_str(), "wb");
    if (!f) std::abort();
    std::fwrite(bytes.data(), 1, bytes.size(), f);
    std::fclose(f);
  }
  std::fprintf(stderr, "datagram_fuzzer: %zu datagrams captured\n", got.size());
  std::exit(0);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool once = [] {
    if (const char* dir = std::getenv("KNOTCAST_FUZZ_WRITE_CORPUS")) WriteCorpus(dir);
    return true;
  }();
  (void)once;
  knotcast::net::ReceiverConfig rc;  // port 0: any free port on this machine
  auto feed = DatagramFeed::Create(rc);
  if (!feed.ok()) return 0;  // no socket to be had: nothing to test
  const auto sink = [](const knotcast::StreamInfo&, const knotcast::net::ReceivedFrame& f) {
    return f.picture && f.picture->width > 0 ? knotcast::Status::Ok() : knotcast::Status::Ok();
  };
  size_t pos = 0;
  for (int n = 0; n < 512 && pos + 3 <= size; ++n) {
    const uint8_t flags = data[pos];
    const size_t len = size_t(data[pos + 1]) | size_t(data[pos + 2]) << 8;
    pos += 3;
    const size_t take = std::min(len, size - pos);
    if (!feed.value()->Feed(data + pos, take, uint16_t(40000 + (flags & 3)), sink, (flags & 0x80) != 0).ok()) break;
    pos += take;
  }
  return 0;
}
