// libFuzzer target: any bytes as a .kc file, through the container reader and
// the decoder, every picture rendered. Nothing may crash, hang or leak; a
// refused stream or record is the expected outcome of most inputs.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "knotcast/container.h"
#include "knotcast/decoder.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  auto reader = knotcast::ContainerReader::FromBytes(std::vector<uint8_t>(data, data + size), "input");
  if (!reader.ok()) return 0;
  // Small caps keep each run fast; the limits themselves are what is tested.
  knotcast::DecoderConfig caps;
  caps.max_width = 320;
  caps.max_height = 240;
  auto decoder = knotcast::Decoder::Create(reader.value()->stream(), caps);
  if (!decoder.ok()) return 0;
  std::vector<uint8_t> packet;
  for (int i = 0; i < 64; ++i) {
    auto more = reader.value()->Next(&packet);
    if (!more.ok() || !more.value()) break;
    if (!decoder.value()->Decode(packet.data(), packet.size()).ok()) decoder.value()->DecodeLost();
    (void)decoder.value()->picture();
    (void)decoder.value()->knots();
  }
  return 0;
}
