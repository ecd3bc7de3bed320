// Uses only the installed public headers: a Decoder, a Tracker seeded on a
// made-up frame, and a container header round trip.
#include <cstdio>
#include <vector>

#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "knotcast/net.h"
#include "knotcast/tracker.h"

int main() {
  knotcast::StreamInfo info;
  info.width = 64;
  info.height = 48;
  auto decoder = knotcast::Decoder::Create(info);
  if (!decoder.ok()) return std::fprintf(stderr, "Decoder::Create: %s\n", decoder.status().message().c_str()), 1;
  if (decoder.value()->picture().width != 64 || decoder.value()->has_view()) return std::fprintf(stderr, "bad decoder\n"), 1;

  auto impairment = knotcast::net::ParseImpairment("loss=0.1,burst=2");
  if (!impairment.ok() || impairment->loss != 0.1) return std::fprintf(stderr, "net::ParseImpairment failed\n"), 1;

  knotcast::TrackerConfig tc;
  tc.detect_face = false;
  tc.max_knots = 16;
  auto tracker = knotcast::Tracker::Create(tc);
  if (!tracker.ok()) return std::fprintf(stderr, "Tracker::Create: %s\n", tracker.status().message().c_str()), 1;
  knotcast::Image frame(64, 48);
  for (int y = 0; y < 48; ++y)
    for (int x = 0; x < 64; ++x)
      for (int c = 0; c < 3; ++c) frame.row(y)[3 * x + c] = static_cast<uint8_t>(((x / 8 + y / 8) % 2) * 200 + 20);
  auto knots = tracker.value()->Reseed(frame.view());
  if (!knots.ok() || knots->knots.empty()) return std::fprintf(stderr, "Tracker::Reseed failed\n"), 1;

  const std::vector<uint8_t> header = knotcast::EncodeStreamHeader(info);
  auto back = knotcast::DecodeStreamHeader(header.data(), header.size());
  if (!back.ok() || back->width != 64) return std::fprintf(stderr, "stream header round trip failed\n"), 1;
  std::printf("consumer ok: %zu knots\n", knots->knots.size());
  return 0;
}
