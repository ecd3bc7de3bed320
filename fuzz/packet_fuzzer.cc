// libFuzzer target: one packet into a decoder in any state. A valid stream
// (seeds/small.kc) is decoded up to a point chosen by the input's first
// byte, then the rest of the input is decoded as the next packet, then the
// stream's following packets: the decoder (its receiver state, what
// Decoder::Decode runs) must refuse or apply it, conceal, and go on without
// crashing.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "receiver_state.h"

#ifndef KNOTCAST_FUZZ_SEED_KC
#error "KNOTCAST_FUZZ_SEED_KC must name the seed stream"
#endif

namespace {

struct Seed {
  knotcast::StreamInfo stream;
  std::vector<std::vector<uint8_t>> packets;
  // states[k]: the receiver after the first k packets (copied for each input,
  // so that no input pays for decoding the stream up to its point).
  std::vector<knotcast::ReceiverState> states;
};

const Seed& TheSeed() {
  static const Seed seed = [] {
    Seed s;
    const char* path = std::getenv("KNOTCAST_FUZZ_STREAM");
    auto reader = knotcast::ContainerReader::Open(path ? path : KNOTCAST_FUZZ_SEED_KC);
    if (!reader.ok()) {
      std::fprintf(stderr, "packet_fuzzer: %s\n", reader.status().message().c_str());
      std::abort();
    }
    s.stream = reader.value()->stream();
    std::vector<uint8_t> p;
    while (true) {
      auto more = reader.value()->Next(&p);
      if (!more.ok() || !more.value()) break;
      s.packets.push_back(p);
    }
    knotcast::ReceiverState state(s.stream, knotcast::DecoderConfig{});
    s.states.push_back(state);
    for (const auto& packet : s.packets) {
      if (!state.Apply(packet.data(), packet.size()).ok()) state.Hold();
      (void)state.picture();
      s.states.push_back(state);
    }
    // KNOTCAST_FUZZ_WRITE_CORPUS=DIR: write each seed packet as an input
    // (its index as the state byte) into DIR and stop: how fuzz/corpus/ was made.
    if (const char* dir = std::getenv("KNOTCAST_FUZZ_WRITE_CORPUS")) {
      for (size_t i = 0; i < s.packets.size(); ++i) {
        const std::string name = std::string(dir) + "/packet-" + std::to_string(i);
        std::FILE* f = std::fopen(name.c_str(), "wb");
        if (!f) std::abort();
        const uint8_t state = uint8_t(i);
        std::fwrite(&state, 1, 1, f);
        std::fwrite(s.packets[i].data(), 1, s.packets[i].size(), f);
        std::fclose(f);
      }
      std::exit(0);
    }
    return s;
  }();
  return seed;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const Seed& seed = TheSeed();
  const size_t before = data[0] % seed.states.size();
  knotcast::ReceiverState state = seed.states[before];
  if (!state.Apply(data + 1, size - 1).ok()) state.Hold();
  (void)state.picture();
  // The stream goes on from whatever the packet did; one more picture at the end.
  for (size_t i = before; i < seed.packets.size() && i < before + 3; ++i)
    if (!state.Apply(seed.packets[i].data(), seed.packets[i].size()).ok()) state.Hold();
  (void)state.picture();
  return 0;
}
