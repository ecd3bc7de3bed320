// The receiver side: packets in, frames out.
#ifndef KNOTCAST_DECODER_H_
#define KNOTCAST_DECODER_H_

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "knotcast/image.h"
#include "knotcast/status.h"
#include "knotcast/stream.h"

namespace knotcast {

// What a decoder accepts of a stream: each within its hard limit (stream.h),
// lower for a small device or a stranger's stream. Decoder::Create refuses a
// config outside the ranges given.
struct DecoderConfig {
  int max_width = kMaxDimension;   // larger streams are refused, 16..kMaxDimension
  int max_height = kMaxDimension;
  int max_knots = kMaxKnots;       // larger views are refused as corrupt, 3..kMaxKnots
  int max_views = kMaxViews;       // streams whose view memory holds more are refused, 1..kMaxViews
  uint32_t max_packet_bytes = kMaxPacketBytes;  // a larger record is refused as corrupt, 1024..kMaxPacketBytes
};

// The config's own range check (Decoder::Create applies it).
Status ValidateDecoderConfig(const DecoderConfig& config);

// The tracked knots a decoder holds (the fixed border knots left out), in
// pixels: what an application needs to drive something else with the
// sender's motion (an avatar, by parallel deformation).
struct DecodedKnots {
  std::vector<Knot> now;      // in the current picture
  std::vector<Knot> in_view;  // where the same knots are in the view the picture is warped from
  // Changes whenever a keyframe (or a knot refresh to another scene) brings
  // other knots; the same value means the same knots, one for one.
  uint32_t family = 0;
};

class Decoder {
 public:
  static Result<std::unique_ptr<Decoder>> Create(const StreamInfo& stream, const DecoderConfig& config = {});
  virtual ~Decoder() = default;

  // Decodes the record of the next frame (size 0: an in-between or unchanged
  // frame; `packet` may then be null). On an error the picture is concealed
  // as if the record had been lost and the error is returned: kInvalidArgument
  // for a null `packet` with a size above 0.
  virtual Status Decode(const uint8_t* packet, size_t size) = 0;
  // The next frame's packet is missing: show the best guess (the last knots).
  virtual void DecodeLost() = 0;

  // The current picture, stream width x height; black until the first keyframe.
  virtual const Image& picture() const = 0;
  virtual bool has_view() const = 0;
  // False from a lost or refused record that may have moved the knots until
  // the next keyframe, or the last frame of the next knot refresh's span,
  // makes them exact again (meanwhile the
  // knots follow later packets from where they were: close, not exact). A
  // streaming receiver asks the sender for a refresh while this is false.
  virtual bool knots_in_sync() const = 0;
  // The views held, per slot of the stream's view memory: 1 + the frame whose
  // record stored the view there, 0 for an empty slot. A streaming receiver
  // reports it (Encoder::AcknowledgeViews) so that the sender predicts only
  // from views it holds.
  virtual std::vector<uint32_t> StoredViews() const = 0;
  // Empty (now and in_view) until the first keyframe.
  virtual DecodedKnots knots() const = 0;
  // The picture of the view shown (the one the knots are warped from), before
  // the warp; empty until the first keyframe.
  virtual const Image& view_picture() const = 0;
};

}  // namespace knotcast

#endif  // KNOTCAST_DECODER_H_
