// The decoder (ReceiverState behind Decoder) on packets built by hand with
// the wire format: every keyframe field out of range is refused and leaves
// the picture alone, motion is bounded, and hostile packets cost bounded
// memory and time.
#include "knotcast/decoder.h"

#include <gtest/gtest.h>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <limits>
#include <random>

#include "big_webp.inc"
#include "knotcast/container.h"
#include "knot_coding.h"
#include "knotcast.pb.h"
#include "receiver_state.h"
#include "still_image.h"
#include "warp.h"
#include "synthetic_clip.h"

namespace knotcast {
namespace {

using demo::MeanAbsDiff;

using Clock = std::chrono::steady_clock;

StreamInfo Stream(int w = 240, int h = 176) {
  StreamInfo s;
  s.width = w;
  s.height = h;
  return s;
}

Image Picture(int w, int h, uint32_t seed) {
  Image img(w, h);
  std::mt19937 rng(seed);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c)
        img.row(y)[3 * x + c] = static_cast<uint8_t>((x * (c + 1) + y * 3 + ((x / 8 + y / 8) % 2) * 90) & 255);
  return img;
}

std::vector<IntPoint> SortedKnots(std::mt19937& rng, int n, int32_t lx, int32_t ly) {
  std::vector<IntPoint> k(n);
  for (IntPoint& p : k) p = IntPoint{int32_t(rng() % (lx + 1)), int32_t(rng() % (ly + 1))};
  std::sort(k.begin(), k.end(), [](IntPoint a, IntPoint b) { return a.y != b.y ? a.y < b.y : a.x < b.x; });
  return k;
}

// A keyframe as the encoder would write it; tests then break one field.
struct KeyframeSpec {
  int width = 240, height = 176;
  std::vector<IntPoint> knots;
  int32_t knot_limit_y = -1;  // limit the knots are coded with; -1: the stream's
  uint32_t view_id = 0, border = 4, quant_step = 3, codec = 0, scale = 0;
  int64_t knot_count = -1;    // -1: knots.size()
  uint32_t version = kBitstreamVersion;  // of the stream: how the knots are coded
  std::vector<uint8_t> image;
};

std::vector<uint8_t> Serialize(const wire::Packet& p) {
  const std::string s = p.SerializeAsString();
  return std::vector<uint8_t>(s.begin(), s.end());
}

std::vector<uint8_t> Keyframe(const KeyframeSpec& k) {
  const int32_t lx = (k.width - 1) * kSubpixel, ly = (k.height - 1) * kSubpixel;
  wire::Packet p;
  wire::Keyframe* kf = p.mutable_keyframe();
  kf->set_view_id(k.view_id);
  kf->set_border_per_edge(k.border);
  kf->set_knot_count(static_cast<uint32_t>(k.knot_count >= 0 ? k.knot_count : int64_t(k.knots.size())));
  const auto knots = EncodeViewKnots(k.knots, lx, k.knot_limit_y >= 0 ? k.knot_limit_y : ly, k.version);
  kf->set_knots(knots.data(), knots.size());
  kf->set_quant_step(k.quant_step);
  kf->set_image_codec(k.codec);
  kf->set_image(k.image.data(), k.image.size());
  kf->set_image_scale(k.scale);
  return Serialize(p);
}

std::vector<uint8_t> MotionPacket(const Motion& m, bool refresh = false) {
  wire::Packet p;
  const auto bytes = EncodeMotion(m);
  if (refresh) {
    p.set_knot_refresh(bytes.data(), bytes.size());
  } else {
    p.set_params(bytes.data(), bytes.size());
  }
  return Serialize(p);
}

KeyframeSpec GoodSpec(uint32_t seed = 1) {
  KeyframeSpec k;
  std::mt19937 rng(seed);
  k.knots = SortedKnots(rng, 30, 239 * kSubpixel, 175 * kSubpixel);
  auto still = EncodeStill(Picture(240, 176, seed), 60);
  EXPECT_TRUE(still.ok());
  if (still.ok()) k.image = still.value();
  return k;
}

std::unique_ptr<Decoder> NewDecoder(const StreamInfo& s = Stream()) {
  auto d = Decoder::Create(s);
  EXPECT_TRUE(d.ok()) << d.status().message();
  return d.ok() ? std::move(d).value() : nullptr;
}

bool AllZero(const Image& img) {
  return std::all_of(img.pixels.begin(), img.pixels.end(), [](uint8_t v) { return v == 0; });
}

TEST(DecoderTest, HandBuiltKeyframeShowsItsPicture) {
  const KeyframeSpec k = GoodSpec();
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  EXPECT_TRUE(AllZero(dec->picture())) << "black until the first keyframe";
  const auto packet = Keyframe(k);
  const Status st = dec->Decode(packet.data(), packet.size());
  ASSERT_TRUE(st.ok()) << st.message();
  EXPECT_TRUE(dec->has_view());
  auto still = DecodeStill(k.image, 0, 240, 176);
  ASSERT_TRUE(still.ok());
  EXPECT_EQ(dec->picture().pixels, still->pixels) << "right after a keyframe the view itself is shown";
  // A motion packet that moves nothing keeps the picture.
  Motion none;
  none.sequence = 1;
  none.steps.assign(k.knots.size(), IntPoint{});
  const auto still_motion = MotionPacket(none);
  ASSERT_TRUE(dec->Decode(still_motion.data(), still_motion.size()).ok());
  EXPECT_EQ(dec->picture().pixels, still->pixels);
}

TEST(DecoderTest, NullPacketWithASizeIsAnInvalidArgument) {
  // Decode(nullptr, 10) used to hand the null pointer to the parser (a crash).
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  EXPECT_EQ(dec->Decode(nullptr, 10).code(), StatusCode::kInvalidArgument);
  const KeyframeSpec k = GoodSpec();
  const auto packet = Keyframe(k);
  ASSERT_TRUE(dec->Decode(packet.data(), packet.size()).ok());
  const std::vector<uint8_t> shown = dec->picture().pixels;
  EXPECT_EQ(dec->Decode(nullptr, 10).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(dec->picture().pixels, shown) << "concealed as a lost record";
  EXPECT_TRUE(dec->Decode(nullptr, 0).ok()) << "no record: an in-between frame";
  EXPECT_TRUE(dec->has_view());
}

TEST(DecoderTest, Av1KeyframeShowsItsPicture) {
  KeyframeSpec k = GoodSpec();
  auto still = EncodeStill(Picture(240, 176, 2), 60, StillCodec::kAv1);
  ASSERT_TRUE(still.ok()) << still.status().message();
  k.image = still.value();
  k.codec = static_cast<uint32_t>(StillCodec::kAv1);
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  const auto packet = Keyframe(k);
  const Status st = dec->Decode(packet.data(), packet.size());
  ASSERT_TRUE(st.ok()) << st.message();
  auto expected = DecodeStill(k.image, k.codec, 240, 176);
  ASSERT_TRUE(expected.ok());
  EXPECT_EQ(dec->picture().pixels, expected->pixels);
  // The same bytes called WebP are refused, and the picture stays.
  k.codec = static_cast<uint32_t>(StillCodec::kWebP);
  const auto mislabelled = Keyframe(k);
  EXPECT_EQ(dec->Decode(mislabelled.data(), mislabelled.size()).code(), StatusCode::kCorrupt);
  EXPECT_EQ(dec->picture().pixels, expected->pixels);
}

// A view update of the picture shown, built by hand: no knot motion, the
// frame coded against the decoder's current picture. `expected` gets what a
// decoder must show after it.
std::vector<uint8_t> ViewUpdatePacket(const Image& shown, const Image& next, bool with_setup, uint32_t view_id = 0,
                                      uint32_t scale = 0, Image* expected = nullptr) {
  const int s = std::clamp<int>(int(scale), 1, kMaxImageScale);
  const Image reference = Shrink(shown, s);
  auto coded = EncodeInter(reference, Shrink(next, s), 60);
  EXPECT_TRUE(coded.ok()) << coded.status().message();
  wire::Packet p;
  wire::ViewUpdate* u = p.mutable_view_update();
  u->set_view_id(view_id);
  if (coded.ok()) {
    if (with_setup) u->set_setup(coded->setup.data(), coded->setup.size());
    u->set_image(coded->frame.data(), coded->frame.size());
    if (expected) {
      auto small = DecodeInter(coded->setup, coded->frame, reference);
      EXPECT_TRUE(small.ok());
      if (small.ok()) *expected = EnlargePicture(small.value(), shown.width, shown.height);
    }
  }
  u->set_image_scale(scale);
  return Serialize(p);
}

TEST(DecoderTest, ViewUpdateReplacesThePictureAndIsCheckedFirst) {
  Image next = Picture(240, 176, 9);
  for (uint8_t& v : next.pixels) v = uint8_t(255 - v);  // far from the keyframe's picture
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  const Image black = dec->picture();
  // Before any keyframe there is nothing to predict from.
  const auto early = ViewUpdatePacket(black, next, true);
  EXPECT_EQ(dec->Decode(early.data(), early.size()).code(), StatusCode::kCorrupt);
  const KeyframeSpec k = GoodSpec();
  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image shown = dec->picture();
  struct Case {
    const char* what;
    std::vector<uint8_t> packet;
  } refused[] = {
      {"no set-up received yet", ViewUpdatePacket(shown, next, false)},
      {"another view", ViewUpdatePacket(shown, next, true, 3)},
      {"scale out of range", ViewUpdatePacket(shown, next, true, 0, 9)},
  };
  for (const Case& c : refused) {
    EXPECT_EQ(dec->Decode(c.packet.data(), c.packet.size()).code(), StatusCode::kCorrupt) << c.what;
    EXPECT_EQ(dec->picture().pixels, shown.pixels) << c.what << ": a refused update leaves the picture";
  }
  Image expected;
  const auto good = ViewUpdatePacket(shown, next, true, 0, 0, &expected);
  const Status st = dec->Decode(good.data(), good.size());
  ASSERT_TRUE(st.ok()) << st.message();
  const Image updated = dec->picture();
  EXPECT_EQ(updated.pixels, expected.pixels) << "the update decoded against the picture shown";
  EXPECT_LT(MeanAbsDiff(updated, next), MeanAbsDiff(shown, next) / 4) << "and it shows the new picture";
  // The set-up is kept for the next update of the same size; half size needs its own.
  const Image third = Picture(240, 176, 10);
  const auto half_without = ViewUpdatePacket(updated, third, false, 0, 2);
  EXPECT_EQ(dec->Decode(half_without.data(), half_without.size()).code(), StatusCode::kCorrupt)
      << "the set-up held is for the full size";
  const auto half = ViewUpdatePacket(updated, third, true, 0, 2, &expected);
  ASSERT_TRUE(dec->Decode(half.data(), half.size()).ok());
  EXPECT_EQ(dec->picture().pixels, expected.pixels);
  const Image after_half = dec->picture();
  const auto again = ViewUpdatePacket(after_half, next, false, 0, 2, &expected);
  ASSERT_TRUE(dec->Decode(again.data(), again.size()).ok()) << "the half-size set-up is now held";
  EXPECT_EQ(dec->picture().pixels, expected.pixels);
}

TEST(DecoderTest, ViewUpdateInAnOlderStreamIsRefused) {
  StreamInfo v3 = Stream();
  v3.version = 3;
  auto dec = NewDecoder(v3);
  ASSERT_TRUE(dec);
  KeyframeSpec spec = GoodSpec();
  spec.version = 3;
  const auto key = Keyframe(spec);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image shown = dec->picture();
  const auto u = ViewUpdatePacket(shown, Picture(240, 176, 4), true);
  EXPECT_EQ(dec->Decode(u.data(), u.size()).code(), StatusCode::kCorrupt);
  EXPECT_EQ(dec->picture().pixels, shown.pixels);
}

// The view update `packet` storing its view in `slot` (version 5).
std::vector<uint8_t> StoredAs(const std::vector<uint8_t>& packet, uint32_t slot) {
  wire::Packet p;
  EXPECT_TRUE(p.ParseFromArray(packet.data(), static_cast<int>(packet.size())));
  p.mutable_view_update()->set_stored_as(slot);
  return Serialize(p);
}

// The view update `packet` predicting also from stored view `slot`.
std::vector<uint8_t> WithExtraReference(const std::vector<uint8_t>& packet, uint32_t slot) {
  wire::Packet p;
  EXPECT_TRUE(p.ParseFromArray(packet.data(), static_cast<int>(packet.size())));
  p.mutable_view_update()->set_extra_reference(slot + 1);
  return Serialize(p);
}

// A knot packet that moves nothing and shows view `to`, coded for a receiver showing `shown`.
std::vector<uint8_t> SwitchPacket(uint32_t to, uint32_t shown, uint32_t sequence, size_t knots,
                                  uint32_t version = kBitstreamVersion) {
  Motion m;
  m.sequence = sequence;
  m.view_id = to;
  m.steps.assign(knots, IntPoint{});
  const auto bytes = EncodeMotion(m, version, shown);
  wire::Packet p;
  p.set_params(bytes.data(), bytes.size());
  return Serialize(p);
}

TEST(DecoderTest, ViewMemorySwitchesBackWithACrossDissolve) {
  // A keyframe in slot 0, an update stored in slot 1, then a knot packet
  // naming slot 0: the first view comes back without its pixels, blended in
  // over the switch's frame and the kDissolveFrames - 1 after it, and exact
  // from then on.
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  const KeyframeSpec k = GoodSpec();
  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image first = dec->picture();
  Image next = Picture(240, 176, 9), expected;
  for (uint8_t& v : next.pixels) v = uint8_t(255 - v);
  const auto update = StoredAs(ViewUpdatePacket(first, next, true, 0, 0, &expected), 1);
  ASSERT_TRUE(dec->Decode(update.data(), update.size()).ok());
  const Image second = dec->picture();
  EXPECT_EQ(second.pixels, expected.pixels);
  const auto back = SwitchPacket(0, 1, 2, k.knots.size());
  ASSERT_TRUE(dec->Decode(back.data(), back.size()).ok());
  double before = MeanAbsDiff(second, first);
  for (uint32_t f = 0; f <= kDissolveFrames; ++f) {
    if (f > 0) {
      ASSERT_TRUE(dec->Decode(nullptr, 0).ok());
    }
    const double d = MeanAbsDiff(dec->picture(), first);
    EXPECT_LT(d, before) << "frame " << f << " of the dissolve";
    if (f < kDissolveFrames) {
      EXPECT_GT(d, 1.0) << "frame " << f << " should still blend";
    }
    before = d;
  }
  EXPECT_LT(before, 0.5) << "the first view, warped to its own knots, after the dissolve";
  // And forward again to the update's view.
  const auto forward = SwitchPacket(1, 0, 2 + kDissolveFrames + 1, k.knots.size());
  ASSERT_TRUE(dec->Decode(forward.data(), forward.size()).ok());
  for (uint32_t f = 0; f < kDissolveFrames; ++f) ASSERT_TRUE(dec->Decode(nullptr, 0).ok());
  EXPECT_LT(MeanAbsDiff(dec->picture(), second), 0.5);
}

TEST(DecoderTest, ViewMemoryRefusesWhatItDoesNotHold) {
  auto dec = NewDecoder();  // a memory of 16 views
  ASSERT_TRUE(dec);
  const KeyframeSpec k = GoodSpec();
  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image shown = dec->picture();
  KeyframeSpec beyond = k;
  beyond.view_id = 16;
  Image next = Picture(240, 176, 9);
  for (uint8_t& v : next.pixels) v = uint8_t(255 - v);
  struct Case {
    const char* what;
    std::vector<uint8_t> packet;
  } refused[] = {
      {"a switch to an empty slot", SwitchPacket(5, 0, 1, k.knots.size())},
      {"a switch beyond the memory", SwitchPacket(16, 0, 1, k.knots.size())},
      {"a keyframe beyond the memory", Keyframe(beyond)},
      {"an update stored beyond the memory", StoredAs(ViewUpdatePacket(shown, next, true), 16)},
      {"an update predicting from an empty slot", WithExtraReference(StoredAs(ViewUpdatePacket(shown, next, true), 1), 5)},
      {"an update predicting from the view it updates", WithExtraReference(StoredAs(ViewUpdatePacket(shown, next, true), 1), 0)},
  };
  for (const Case& c : refused) {
    EXPECT_EQ(dec->Decode(c.packet.data(), c.packet.size()).code(), StatusCode::kCorrupt) << c.what;
    EXPECT_EQ(dec->picture().pixels, shown.pixels) << c.what;
  }
  // A view of other knots (another keyframe's) cannot be switched to.
  KeyframeSpec other = GoodSpec(2);
  other.knots.resize(20);
  other.view_id = 1;
  const auto key2 = Keyframe(other);
  ASSERT_TRUE(dec->Decode(key2.data(), key2.size()).ok());
  const Image shown2 = dec->picture();
  const auto to_first = SwitchPacket(0, 1, 6, other.knots.size());
  EXPECT_EQ(dec->Decode(to_first.data(), to_first.size()).code(), StatusCode::kCorrupt);
  EXPECT_EQ(dec->picture().pixels, shown2.pixels);

  // Before version 5 a knot packet names the only view there is.
  StreamInfo v4 = Stream();
  v4.version = 4;
  auto old = NewDecoder(v4);
  ASSERT_TRUE(old);
  KeyframeSpec k4 = k;
  k4.version = 4;
  const auto key4 = Keyframe(k4);
  ASSERT_TRUE(old->Decode(key4.data(), key4.size()).ok());
  const auto named = SwitchPacket(1, 0, 1, k.knots.size(), 4);
  EXPECT_EQ(old->Decode(named.data(), named.size()).code(), StatusCode::kCorrupt);
  KeyframeSpec second_slot = k4;
  second_slot.view_id = 1;
  const auto key3 = Keyframe(second_slot);
  EXPECT_EQ(old->Decode(key3.data(), key3.size()).code(), StatusCode::kCorrupt) << "a version 4 memory holds one view";

  // The stream's memory is range-checked and bounded by the decoder's limit.
  StreamInfo big = Stream();
  big.view_memory = kMaxViews + 1;
  EXPECT_FALSE(ValidateStreamInfo(big).ok());
  big.view_memory = 0;
  EXPECT_FALSE(ValidateStreamInfo(big).ok());
  wire::StreamHeader h;
  h.set_version(5), h.set_width(240), h.set_height(176), h.set_fps_num(30), h.set_fps_den(1), h.set_view_memory(0);
  const std::string hb = h.SerializeAsString();
  EXPECT_EQ(DecodeStreamHeader(reinterpret_cast<const uint8_t*>(hb.data()), hb.size()).status().code(), StatusCode::kCorrupt);
  big.view_memory = 32;
  DecoderConfig limits;
  limits.max_views = 16;
  EXPECT_EQ(Decoder::Create(big, limits).status().code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(Decoder::Create(big).ok());
}

TEST(DecoderTest, LimitsAreConfigurableWithinTheHardOnes) {
  auto refused = [](auto change) {
    DecoderConfig c;
    change(c);
    return Decoder::Create(Stream(), c).status().code() == StatusCode::kInvalidArgument;
  };
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_width = 15; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_height = kMaxDimension + 1; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_knots = 2; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_knots = kMaxKnots + 1; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_views = 0; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_views = kMaxViews + 1; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_packet_bytes = 1023; }));
  EXPECT_TRUE(refused([](DecoderConfig& c) { c.max_packet_bytes = kMaxPacketBytes + 1; }));
  // A stream larger than the config takes is refused; a packet larger than
  // its packet cap is refused as corrupt and nothing changes.
  DecoderConfig narrow;
  narrow.max_width = 200;
  EXPECT_EQ(Decoder::Create(Stream(), narrow).status().code(), StatusCode::kInvalidArgument);
  const auto packet = Keyframe(GoodSpec());
  ASSERT_GT(packet.size(), 1024u);
  DecoderConfig small_packets;
  small_packets.max_packet_bytes = uint32_t(packet.size() - 1);
  auto capped = Decoder::Create(Stream(), small_packets);
  ASSERT_TRUE(capped.ok());
  EXPECT_EQ(capped.value()->Decode(packet.data(), packet.size()).code(), StatusCode::kCorrupt);
  EXPECT_FALSE(capped.value()->has_view());
  small_packets.max_packet_bytes = uint32_t(packet.size());
  auto enough = Decoder::Create(Stream(), small_packets);
  ASSERT_TRUE(enough.ok());
  EXPECT_TRUE(enough.value()->Decode(packet.data(), packet.size()).ok());
  // The knot cap: a keyframe with more knots than max_knots is corrupt.
  DecoderConfig few_knots;
  few_knots.max_knots = 10;
  auto few = Decoder::Create(Stream(), few_knots);
  ASSERT_TRUE(few.ok());
  EXPECT_EQ(few.value()->Decode(packet.data(), packet.size()).code(), StatusCode::kCorrupt);
}

TEST(DecoderTest, MutatedViewUpdatesNeverCrash) {
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  const auto key = Keyframe(GoodSpec());
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image shown = dec->picture();
  const auto good = ViewUpdatePacket(shown, Picture(240, 176, 6), true);
  std::mt19937 rng(17);
  int refused = 0;
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<uint8_t> bad = good;
    for (int k = 0; k < 1 + int(rng() % 3); ++k) bad[rng() % bad.size()] ^= uint8_t(1 + rng() % 255);
    auto fresh = NewDecoder();
    ASSERT_TRUE(fresh);
    ASSERT_TRUE(fresh->Decode(key.data(), key.size()).ok());
    const Status st = fresh->Decode(bad.data(), bad.size());
    if (!st.ok()) {
      ++refused;
      EXPECT_EQ(fresh->picture().pixels, shown.pixels) << "trial " << trial << ": " << st.message();
    }
    EXPECT_EQ(fresh->picture().width, 240);
  }
  EXPECT_GT(refused, 0);
}

TEST(DecoderTest, ToneChangesTheColoursUntilTheNextKeyframe) {
  const KeyframeSpec k = GoodSpec();
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image view = dec->picture();
  Motion m;
  m.sequence = 1;
  m.steps.assign(k.knots.size(), IntPoint{});
  m.tone = true;
  const int32_t gain[3] = {-32, 0, 16}, offset[3] = {10, -5, 0};
  std::copy(gain, gain + 3, m.gain), std::copy(offset, offset + 3, m.offset);
  const auto toned = MotionPacket(m);
  ASSERT_TRUE(dec->Decode(toned.data(), toned.size()).ok());
  Image expected = view;
  for (size_t i = 0; i < expected.pixels.size(); ++i) {
    const int c = int(i % 3);
    expected.pixels[i] = uint8_t(std::clamp((view.pixels[i] * (128 + gain[c]) + 64) / 128 + offset[c], 0, 255));
  }
  EXPECT_EQ(dec->picture().pixels, expected.pixels) << "(128 + gain) / 128 x the view + offset, per channel";
  ASSERT_TRUE(dec->Decode(nullptr, 0).ok());
  EXPECT_EQ(dec->picture().pixels, expected.pixels) << "the tone stays";
  Motion plain;
  plain.sequence = 3;
  plain.steps.assign(k.knots.size(), IntPoint{});
  const auto untoned = MotionPacket(plain);
  ASSERT_TRUE(dec->Decode(untoned.data(), untoned.size()).ok());
  EXPECT_EQ(dec->picture().pixels, expected.pixels) << "a packet without a tone keeps it";
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  EXPECT_EQ(dec->picture().pixels, view.pixels) << "a keyframe starts from its own colours";
}

TEST(DecoderTest, KeyframeFieldsOutOfRangeAreRefused) {
  struct Case {
    const char* what;
    std::function<void(KeyframeSpec*)> breakit;
    StatusCode code;
  };
  std::mt19937 rng(3);
  const Case cases[] = {
      {"view id 64", [](KeyframeSpec* k) { k->view_id = kMaxViews; }, StatusCode::kCorrupt},
      {"view id 2^32-1", [](KeyframeSpec* k) { k->view_id = 0xFFFFFFFFu; }, StatusCode::kCorrupt},
      {"1 border knot per edge", [](KeyframeSpec* k) { k->border = 1; }, StatusCode::kCorrupt},
      {"65 border knots per edge", [](KeyframeSpec* k) { k->border = kMaxBorderPerEdge + 1; }, StatusCode::kCorrupt},
      {"1025 knots", [](KeyframeSpec* k) { k->knot_count = kMaxKnots + 1; }, StatusCode::kCorrupt},
      {"2^32-1 knots", [](KeyframeSpec* k) { k->knot_count = 0xFFFFFFFFu; }, StatusCode::kCorrupt},
      {"quantiser step 0", [](KeyframeSpec* k) { k->quant_step = 0; }, StatusCode::kCorrupt},
      {"quantiser step 65", [](KeyframeSpec* k) { k->quant_step = kMaxQuantStep + 1; }, StatusCode::kCorrupt},
      {"unknown picture codec", [](KeyframeSpec* k) { k->codec = 7; }, StatusCode::kUnsupported},
      {"no picture", [](KeyframeSpec* k) { k->image.clear(); }, StatusCode::kCorrupt},
      {"picture garbage", [](KeyframeSpec* k) { k->image.assign(300, 0x5A); }, StatusCode::kCorrupt},
      {"picture cut short", [](KeyframeSpec* k) { k->image.resize(k->image.size() / 3); }, StatusCode::kCorrupt},
      {"picture of another size",
       [](KeyframeSpec* k) { k->image = EncodeStill(Picture(480, 352, 2), 50).value(); }, StatusCode::kCorrupt},
      {"picture scale 5", [](KeyframeSpec* k) { k->scale = kMaxImageScale + 1; }, StatusCode::kCorrupt},
      {"knot below the picture",
       [](KeyframeSpec* k) {
         k->knots.back().y = 176 * kSubpixel;
         k->knot_limit_y = 200 * kSubpixel;
       },
       StatusCode::kCorrupt},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.what);
    KeyframeSpec k = GoodSpec();
    c.breakit(&k);
    const auto packet = Keyframe(k);
    // On a fresh decoder: refused, no view, still black.
    auto dec = NewDecoder();
    ASSERT_TRUE(dec);
    const Status st = dec->Decode(packet.data(), packet.size());
    EXPECT_FALSE(st.ok());
    EXPECT_EQ(st.code(), c.code) << st.message();
    EXPECT_FALSE(dec->has_view());
    EXPECT_TRUE(AllZero(dec->picture()));
    // After a good keyframe: refused, and the good view stays on screen.
    auto dec2 = NewDecoder();
    const auto good = Keyframe(GoodSpec(5));
    ASSERT_TRUE(dec2->Decode(good.data(), good.size()).ok());
    const Image before = dec2->picture();
    EXPECT_FALSE(dec2->Decode(packet.data(), packet.size()).ok());
    EXPECT_TRUE(dec2->has_view());
    EXPECT_EQ(dec2->picture().pixels, before.pixels);
  }
}

TEST(DecoderTest, MotionIsBounded) {
  const KeyframeSpec k = GoodSpec();
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  // Motion before any keyframe is refused; an empty record is an unchanged frame.
  Motion m;
  m.sequence = 0;
  m.steps.assign(k.knots.size(), IntPoint{1, 0});
  const auto early = MotionPacket(m);
  EXPECT_EQ(dec->Decode(early.data(), early.size()).code(), StatusCode::kCorrupt);
  EXPECT_TRUE(dec->Decode(nullptr, 0).ok());
  EXPECT_TRUE(AllZero(dec->picture()));

  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  const Image view = dec->picture();
  // A knot sent far outside the picture (beyond a frame's width) is refused.
  Motion far;
  far.sequence = 2;
  far.steps.assign(k.knots.size(), IntPoint{});
  far.steps[3] = IntPoint{kMaxMotionSteps, 0};
  const auto bad = MotionPacket(far);
  EXPECT_EQ(dec->Decode(bad.data(), bad.size()).code(), StatusCode::kCorrupt);
  EXPECT_EQ(dec->picture().pixels, view.pixels) << "a refused packet is concealed: the picture holds";
  // A real move then works and changes the picture.
  Motion ok;
  ok.sequence = 3;
  ok.steps.assign(k.knots.size(), IntPoint{});
  for (size_t i = 0; i < ok.steps.size(); i += 2) ok.steps[i] = IntPoint{4, -3};
  const auto good = MotionPacket(ok);
  ASSERT_TRUE(dec->Decode(good.data(), good.size()).ok());
  EXPECT_NE(dec->picture().pixels, view.pixels);
  // A knot count the view does not have is not a crash either way.
  Motion wrong = ok;
  wrong.steps.resize(k.knots.size() + 50, IntPoint{7, 7});
  const auto longer = MotionPacket(wrong);
  (void)dec->Decode(longer.data(), longer.size());
  EXPECT_EQ(dec->picture().pixels.size(), 240u * 176 * 3);
}

TEST(DecoderTest, PredictionFromAHistoryItLacksIsRefused) {
  // Right after a keyframe there is no history: a packet that predicts from
  // the previous motion or the subspace is refused (and concealed); after one
  // motion there is a previous motion and one direction, not two, and no
  // second-order term; a knot refresh may never predict from the history.
  const KeyframeSpec k = GoodSpec();
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  Motion velocity;
  velocity.sequence = 1;
  velocity.velocity = 4;
  velocity.steps.assign(k.knots.size(), IntPoint{});
  Motion subspace = velocity;
  subspace.velocity = 0;
  subspace.subspace = {3};
  for (const Motion* m : {&velocity, &subspace}) {
    const auto p = MotionPacket(*m);
    EXPECT_EQ(dec->Decode(p.data(), p.size()).code(), StatusCode::kCorrupt);
  }
  Motion plain;
  plain.sequence = 1;
  plain.steps.assign(k.knots.size(), IntPoint{});
  for (size_t i = 0; i < plain.steps.size(); i += 3) plain.steps[i] = IntPoint{2, 1};
  const auto first = MotionPacket(plain);
  ASSERT_TRUE(dec->Decode(first.data(), first.size()).ok());
  const Image before = dec->picture();
  Motion early = velocity;
  early.sequence = 2;
  early.acceleration = 2;
  const auto one_motion = MotionPacket(early);
  EXPECT_EQ(dec->Decode(one_motion.data(), one_motion.size()).code(), StatusCode::kCorrupt)
      << "one motion is not enough for the second-order term";
  subspace.sequence = velocity.sequence = 2;
  const auto one = MotionPacket(subspace);
  EXPECT_TRUE(dec->Decode(one.data(), one.size()).ok()) << "one motion: one direction";
  subspace.sequence = 3;
  subspace.subspace = {3, 1};
  const auto two = MotionPacket(subspace);
  EXPECT_EQ(dec->Decode(two.data(), two.size()).code(), StatusCode::kCorrupt);
  Motion second = velocity;
  second.sequence = 3;
  second.acceleration = 2;
  const auto order2 = MotionPacket(second);
  EXPECT_TRUE(dec->Decode(order2.data(), order2.size()).ok()) << "two motions: the second-order term";
  velocity.sequence = 4;
  const auto refresh = MotionPacket(velocity, true);
  EXPECT_EQ(dec->Decode(refresh.data(), refresh.size()).code(), StatusCode::kCorrupt);
  const auto again = MotionPacket(velocity);
  EXPECT_TRUE(dec->Decode(again.data(), again.size()).ok());
  EXPECT_NE(dec->picture().pixels, before.pixels) << "the previous motion, repeated";
}

TEST(DecoderTest, OversizedPictureIsRefusedBeforeDecoding) {
  // 2.6 kB of WebP that expand to 8192x8192 (200 MB of pixels), sent in a
  // keyframe of a 240x176 stream. The size is wrong, so it must be refused;
  // it should be refused from its header, without decoding a picture 1600
  // times larger than the stream's.
  KeyframeSpec k = GoodSpec();
  k.image.assign(kBigWebp8192, kBigWebp8192 + sizeof(kBigWebp8192));
  const auto packet = Keyframe(k);
  auto dec = NewDecoder();
  ASSERT_TRUE(dec);
  rusage before{}, after{};
  getrusage(RUSAGE_SELF, &before);
  const auto t0 = Clock::now();
  const Status st = dec->Decode(packet.data(), packet.size());
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  getrusage(RUSAGE_SELF, &after);
  EXPECT_EQ(st.code(), StatusCode::kCorrupt) << st.message();
  const double grown_mb = (after.ru_maxrss - before.ru_maxrss) / 1024.0;
  std::printf("oversized picture: refused in %.2f s, peak memory grew by %.0f MB\n", seconds, grown_mb);
  EXPECT_LT(grown_mb, 64) << "the decoder decoded the whole 8192x8192 picture before checking its size";
}

TEST(DecoderTest, FoldedMeshCostIsBounded) {
  // 1024 knots (the limit) on a 1280x720 stream, then one small parameter
  // packet that sends them alternately towards opposite far corners (all
  // within the allowed bound): every triangle of the folded mesh then spans
  // the frame. One frame must still decode in a bounded time, not a
  // thousand frame areas of drawing.
  const int w = 1280, h = 720;
  const int32_t lx = (w - 1) * kSubpixel, ly = (h - 1) * kSubpixel;
  std::mt19937 rng(9);
  KeyframeSpec k;
  k.width = w;
  k.height = h;
  k.quant_step = 8;
  k.knots = SortedKnots(rng, kMaxKnots, lx, ly);
  k.image = EncodeStill(Picture(w, h, 4), 30).value();
  auto dec = NewDecoder(Stream(w, h));
  ASSERT_TRUE(dec);
  const auto key = Keyframe(k);
  ASSERT_TRUE(dec->Decode(key.data(), key.size()).ok());
  (void)dec->picture();
  // An ordinary frame for scale: every knot a little to the right.
  Motion small;
  small.sequence = 1;
  small.steps.assign(kMaxKnots, IntPoint{1, 0});
  const auto ordinary = MotionPacket(small);
  auto t0 = Clock::now();
  ASSERT_TRUE(dec->Decode(ordinary.data(), ordinary.size()).ok());
  (void)dec->picture();
  const double normal = std::chrono::duration<double>(Clock::now() - t0).count();
  Motion fold;
  fold.sequence = 2;
  fold.steps.resize(kMaxKnots);
  for (int i = 0; i < kMaxKnots; ++i) {
    const int64_t tx = (i % 2) ? -lx + 8 : 2 * lx - 8, ty = ((i / 2) % 2) ? -ly + 8 : 2 * ly - 8;
    fold.steps[i] = IntPoint{int32_t((tx - k.knots[i].x - kSubpixel) / 8), int32_t((ty - k.knots[i].y) / 8)};
  }
  const auto folding = MotionPacket(fold);
  t0 = Clock::now();
  const Status st = dec->Decode(folding.data(), folding.size());
  (void)dec->picture();
  const double folded = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf("1280x720, 1024 knots: ordinary frame %.3f s, folded frame %.3f s (packet %zu bytes)\n", normal, folded,
              folding.size());
  if (!st.ok()) {
    std::printf("folding packet refused: %s\n", st.message().c_str());
    return;  // refusing such a packet is a fine answer too
  }
  EXPECT_LT(folded, 1.0) << "one " << folding.size() << "-byte packet costs " << folded << " s to show";
}

// A packet moving every knot by `global` steps over `span` frames.
std::vector<uint8_t> Shift(uint32_t frame, IntPoint global, uint32_t span, size_t knots, bool refresh = false) {
  Motion m;
  m.sequence = frame & 15;
  m.span = span;
  m.global = global;
  m.steps.assign(knots, IntPoint{});
  return MotionPacket(m, refresh);
}

int32_t MaxKnotX(const ReceiverState& rs) {
  int32_t mx = std::numeric_limits<int32_t>::min();
  for (const IntPoint& k : rs.knots()) mx = std::max(mx, k.x);
  return mx;
}

TEST(DecoderTest, RbfInTimeStaysWithinTheBoundsOnUnevenSpans) {
  // Four knots, a 300-pixel move in one frame, then sixteen still frames:
  // the spline through those packets would swing far past both; the knots
  // must stay within the bounds every packet is held to (found in review:
  // x reached 1296 px on a 240-pixel picture).
  StreamInfo s = Stream();
  s.inbetween = InbetweenKind::kRbfTime;
  ReceiverState rs(s, DecoderConfig{});
  KeyframeSpec spec = GoodSpec();
  spec.quant_step = 1;
  spec.border = 2;
  spec.knots = {{900, 700}, {980, 700}, {940, 740}, {1020, 740}};
  const auto key = Keyframe(spec);
  ASSERT_TRUE(rs.Apply(key.data(), key.size()).ok());
  const size_t n = spec.knots.size();
  uint32_t frame = 1;
  auto send = [&](IntPoint g, uint32_t span) {
    for (uint32_t j = 0; j < span; ++j, ++frame) {
      const auto p = j == 0 ? Shift(frame, g, span, n) : std::vector<uint8_t>();
      const Status st = rs.Apply(p.data(), p.size());
      EXPECT_TRUE(st.ok()) << "frame " << frame << ": " << st.message();
      EXPECT_LE(MaxKnotX(rs), 2 * 240 * kSubpixel) << "frame " << frame;
    }
  };
  send({0, 0}, 4);
  send({2400, 0}, 1);
  send({0, 0}, 16);
}

TEST(DecoderTest, FoldedMeshIsDrawnBackToFront) {
  // Nine knots on a grid; the middle one pushed far to the right, past its
  // neighbour, turns triangles over. The picture must be the reference
  // warp (WarpMeshReference: the last triangle that holds a pixel wins) of
  // the triangles sorted by area now over area in the view, turned-over
  // ones first: what is in front covers what it hides. Before version 5 the
  // mesh's own order is drawn.
  KeyframeSpec spec = GoodSpec();
  spec.quant_step = 8;
  spec.knots.clear();
  for (int y = 1; y <= 3; ++y)
    for (int x = 1; x <= 3; ++x) spec.knots.push_back(IntPoint{x * 60 * kSubpixel, y * 44 * kSubpixel});
  Motion m;
  m.sequence = 1;
  m.steps.assign(spec.knots.size(), IntPoint{});
  m.steps[4] = IntPoint{2 * 60 * kSubpixel / 8 * 3 / 2, 0};  // 90 px right: past the knot at x 180
  wire::Packet p;
  for (uint32_t version : {5u, 4u}) {
    StreamInfo s = Stream();
    s.version = version;
    ReceiverState rs(s, DecoderConfig{});
    spec.version = version;
    const auto key = Keyframe(spec);
    ASSERT_TRUE(rs.Apply(key.data(), key.size()).ok());
    const auto bytes = EncodeMotion(m, version);
    p.set_params(bytes.data(), bytes.size());
    const auto move = Serialize(p);
    ASSERT_TRUE(rs.Apply(move.data(), move.size()).ok()) << "version " << version;
    const View& view = rs.view();
    std::vector<Knot> now(rs.knots().size());
    for (size_t i = 0; i < now.size(); ++i) now[i] = Knot{rs.knots()[i].x / 8.0f, rs.knots()[i].y / 8.0f};
    auto area = [](const std::vector<Knot>& k, const Triangle& t) {
      return (double(k[t.b].x) - k[t.a].x) * (double(k[t.c].y) - k[t.a].y) -
             (double(k[t.b].y) - k[t.a].y) * (double(k[t.c].x) - k[t.a].x);
    };
    std::vector<Triangle> order = view.mesh;
    size_t turned = 0;
    for (const Triangle& t : order) turned += area(now, t) < 0;
    ASSERT_GT(turned, 0u) << "the move should turn triangles over";
    if (version >= 5)
      std::stable_sort(order.begin(), order.end(), [&](const Triangle& a, const Triangle& b) {
        return area(now, a) / area(view.knots_px, a) < area(now, b) / area(view.knots_px, b);
      });
    Image expected = view.image;
    WarpMeshReference(view.image, view.knots_px, now, order, &expected);
    EXPECT_LT(MeanAbsDiff(rs.picture(), expected), 0.05) << "version " << version;
    if (version >= 5) {
      Image mesh_order = view.image;
      WarpMeshReference(view.image, view.knots_px, now, view.mesh, &mesh_order);
      EXPECT_GT(MeanAbsDiff(rs.picture(), mesh_order), 0.5) << "the order should show";
    }
  }
}

TEST(DecoderTest, KnotRefreshWithRbfInTimeIsExactFromItsSpanOn) {
  // Two receivers, one losing a packet: from the end of the next refresh's
  // span on, both show the same knots on every frame (the spline restarts
  // from the refresh), and the lossy one says it is out of sync until then.
  StreamInfo s = Stream();
  s.inbetween = InbetweenKind::kRbfTime;
  ReceiverState sender(s, DecoderConfig{}), lossy(s, DecoderConfig{});
  const KeyframeSpec spec = GoodSpec(3);
  const auto key = Keyframe(spec);
  ASSERT_TRUE(sender.Apply(key.data(), key.size()).ok());
  ASSERT_TRUE(lossy.Apply(key.data(), key.size()).ok());
  const size_t n = spec.knots.size();
  const std::vector<IntPoint> moves = {{1, 0}, {2, 1}, {1, 1}, {3, -1}, {2, 0}, {1, 2}, {-1, 1}, {2, 2}, {0, 1}, {1, -2}};
  uint32_t frame = 1;
  int refreshes_seen = 0;
  bool lost = false;
  for (size_t k = 0; k < moves.size(); ++k) {
    const bool refresh = k == 5;  // a refresh carries the whole motion from the view
    IntPoint g = moves[k];
    if (refresh) {
      g = IntPoint{0, 0};
      for (size_t j = 0; j <= k; ++j) g.x += moves[j].x, g.y += moves[j].y;
    }
    const auto p = Shift(frame, g, 4, n, refresh);
    refreshes_seen += refresh;
    for (uint32_t j = 0; j < 4; ++j, ++frame) {
      const std::vector<uint8_t> rec = j == 0 ? p : std::vector<uint8_t>();
      ASSERT_TRUE(sender.Apply(rec.data(), rec.size()).ok());
      if (k == 2 && j == 0) {
        lossy.Hold();  // this packet is lost
        lost = true;
      } else {
        ASSERT_TRUE(lossy.Apply(rec.data(), rec.size()).ok());
      }
      const bool refresh_done = refreshes_seen > 0 && (k > 5 || j == 3);
      if (lost && !refresh_done) {
        EXPECT_FALSE(lossy.knots_in_sync()) << "frame " << frame;
      } else {
        EXPECT_TRUE(lossy.knots_in_sync()) << "frame " << frame;
      }
      if (refresh_done) {
        ASSERT_EQ(lossy.knots().size(), sender.knots().size());
        for (size_t i = 0; i < lossy.knots().size(); ++i) {
          EXPECT_EQ(lossy.knots()[i].x, sender.knots()[i].x) << "frame " << frame << " knot " << i;
          EXPECT_EQ(lossy.knots()[i].y, sender.knots()[i].y) << "frame " << frame << " knot " << i;
        }
      }
    }
  }
}

}  // namespace
}  // namespace knotcast
