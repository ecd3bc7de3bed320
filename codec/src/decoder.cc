#include "knotcast/decoder.h"

#include <algorithm>
#include <string>

#include "knotcast/container.h"
#include "receiver_state.h"

namespace knotcast {
namespace {

class DecoderImpl final : public Decoder {
 public:
  DecoderImpl(const StreamInfo& s, const DecoderConfig& c) : state_(s, c) {}
  Status Decode(const uint8_t* packet, size_t size) override {
    // The parser would read `size` bytes from the null pointer.
    Status st = !packet && size > 0 ? InvalidArgument("decoder: a null packet of " + std::to_string(size) + " bytes")
                                    : state_.Apply(packet, size);
    if (!st.ok()) state_.Hold();
    return st;
  }
  void DecodeLost() override { state_.Hold(); }
  const Image& picture() const override { return state_.picture(); }  // renders on first use
  bool has_view() const override { return state_.has_view(); }
  bool knots_in_sync() const override { return state_.knots_in_sync(); }
  std::vector<uint32_t> StoredViews() const override { return state_.stored_at(); }
  DecodedKnots knots() const override {
    DecodedKnots k;
    if (!state_.has_view()) return k;
    const View& v = state_.view();
    const std::vector<IntPoint>& now = state_.knots();
    for (size_t i = size_t(v.border); i < v.knots_px.size() && i < now.size(); ++i) {
      k.in_view.push_back(v.knots_px[i]);
      k.now.push_back(Knot{now[i].x / float(kSubpixel), now[i].y / float(kSubpixel)});
    }
    k.family = v.family;
    return k;
  }
  const Image& view_picture() const override {
    static const Image kEmpty;
    return state_.has_view() ? state_.view().image : kEmpty;
  }

 private:
  mutable ReceiverState state_;  // picture() renders lazily
};

}  // namespace

Status ValidateDecoderConfig(const DecoderConfig& c) {
  if (c.max_width < 16 || c.max_width > kMaxDimension || c.max_height < 16 || c.max_height > kMaxDimension)
    return InvalidArgument("DecoderConfig: max_width and max_height must be 16.." + std::to_string(kMaxDimension));
  if (c.max_knots < 3 || c.max_knots > kMaxKnots)
    return InvalidArgument("DecoderConfig: max_knots must be 3.." + std::to_string(kMaxKnots));
  if (c.max_views < 1 || c.max_views > kMaxViews)
    return InvalidArgument("DecoderConfig: max_views must be 1.." + std::to_string(kMaxViews));
  if (c.max_packet_bytes < 1024 || c.max_packet_bytes > kMaxPacketBytes)
    return InvalidArgument("DecoderConfig: max_packet_bytes must be 1024.." + std::to_string(kMaxPacketBytes));
  return Status::Ok();
}

Result<std::unique_ptr<Decoder>> Decoder::Create(const StreamInfo& stream, const DecoderConfig& config) {
  KNOTCAST_RETURN_IF_ERROR(ValidateDecoderConfig(config));
  KNOTCAST_RETURN_IF_ERROR(ValidateStreamInfo(stream));
  if (stream.width > config.max_width || stream.height > config.max_height)
    return InvalidArgument("stream is larger than this decoder accepts");
  if (stream.view_memory > uint32_t(config.max_views))
    return InvalidArgument("stream keeps more views than this decoder accepts");
  return std::unique_ptr<Decoder>(new DecoderImpl(stream, config));
}

}  // namespace knotcast
