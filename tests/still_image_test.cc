// Still-image coding of views: WebP and AV1 round trips, odd sizes, the
// size search, and hostile AV1 data (wrong size, wrong format, truncated,
// mutated) refused without a crash.
#include "still_image.h"
#include "synthetic_clip.h"

#include <aom/aom_encoder.h>
#include <aom/aomcx.h>
#include <gtest/gtest.h>
#include <sys/resource.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <random>
#include <string>
#include <tuple>

namespace knotcast {
namespace {

using demo::MeanAbsDiff;

// Smooth gradients with a few edges: something like a picture, so that the
// size of a coded picture falls with its quality the way it does on video.
Image Picture(int w, int h, uint32_t seed) {
  Image img(w, h);
  std::mt19937 rng(seed);
  const int cx = int(rng() % uint32_t(w)), cy = int(rng() % uint32_t(h));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double r = std::hypot(x - cx, y - cy);
      const int disc = r < std::min(w, h) / 3 ? 60 : 0;
      for (int c = 0; c < 3; ++c)
        img.row(y)[3 * x + c] = static_cast<uint8_t>(std::clamp(40 + (x * (c + 2)) / 3 + y / (c + 1) + disc, 0, 255));
    }
  return img;
}

constexpr uint32_t kAv1 = static_cast<uint32_t>(StillCodec::kAv1);

TEST(StillImageTest, Av1RoundTripsAtEvenAndOddSizes) {
  for (auto [w, h] : {std::pair{240, 176}, std::pair{59, 45}, std::pair{17, 16}}) {
    const Image pic = Picture(w, h, 3);
    auto coded = EncodeStill(pic, 80, StillCodec::kAv1);
    ASSERT_TRUE(coded.ok()) << coded.status().message();
    auto a = DecodeStill(coded.value(), kAv1, w, h);
    ASSERT_TRUE(a.ok()) << a.status().message();
    auto b = DecodeStill(coded.value(), kAv1, w, h);
    ASSERT_TRUE(b.ok());
    EXPECT_EQ(a->pixels, b->pixels) << "decoding is exact: encoder and decoder must hold the same view";
    EXPECT_LT(MeanAbsDiff(a.value(), pic), 6.0) << w << "x" << h;
    // No temporal delimiter: the data starts with the sequence header OBU (type 1).
    EXPECT_EQ((coded.value()[0] >> 3) & 15, 1);
  }
}

TEST(StillImageTest, Av1SizeFallsWithQuality) {
  const Image pic = Picture(240, 176, 5);
  size_t previous = SIZE_MAX;
  for (int q : {90, 60, 30, 1}) {
    auto coded = EncodeStill(pic, q, StillCodec::kAv1);
    ASSERT_TRUE(coded.ok());
    EXPECT_LE(coded->size(), previous) << "quality " << q;
    previous = coded->size();
  }
}

TEST(StillImageTest, SizeSearchFitsTheBudgetWithBothCodecs) {
  const Image pic = Picture(240, 176, 7);
  for (StillCodec codec : {StillCodec::kWebP, StillCodec::kAv1}) {
    for (size_t budget : {400u, 1500u, 6000u}) {
      PictureHint hint;
      auto coded = EncodePicture(pic, budget, &hint, codec);
      ASSERT_TRUE(coded.ok()) << coded.status().message();
      EXPECT_LE(coded->bytes.size(), budget) << "codec " << int(codec) << " budget " << budget;
      auto back = DecodePicture(coded->bytes, static_cast<uint32_t>(codec), coded->scale, 240, 176);
      ASSERT_TRUE(back.ok()) << back.status().message();
      EXPECT_EQ(back->width, 240);
      EXPECT_EQ(back->height, 176);
    }
  }
}

TEST(StillImageTest, Av1OfTheWrongSizeIsRefused) {
  auto coded = EncodeStill(Picture(64, 48, 1), 50, StillCodec::kAv1);
  ASSERT_TRUE(coded.ok());
  EXPECT_EQ(DecodeStill(coded.value(), kAv1, 64, 50).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(DecodeStill(coded.value(), kAv1, 66, 48).status().code(), StatusCode::kCorrupt);
  // WebP bytes labelled AV1, and AV1 bytes labelled WebP.
  auto webp = EncodeStill(Picture(64, 48, 1), 50, StillCodec::kWebP);
  ASSERT_TRUE(webp.ok());
  EXPECT_EQ(DecodeStill(webp.value(), kAv1, 64, 48).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(DecodeStill(coded.value(), 0, 64, 48).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(DecodeStill(coded.value(), 2, 64, 48).status().code(), StatusCode::kUnsupported);
}

TEST(StillImageTest, OversizedAv1IsRefusedBeforeDecoding) {
  // A flat 2048x2048 AV1 picture is a few hundred bytes; in a 240x176 stream
  // it must be refused from its sequence header, without 12 MB of decoding.
  Image flat(2048, 2048);
  std::fill(flat.pixels.begin(), flat.pixels.end(), uint8_t(100));
  auto coded = EncodeStill(flat, 1, StillCodec::kAv1);
  ASSERT_TRUE(coded.ok());
  ASSERT_LT(coded->size(), 4096u);
  rusage before{}, after{};
  getrusage(RUSAGE_SELF, &before);
  EXPECT_EQ(DecodeStill(coded.value(), kAv1, 240, 176).status().code(), StatusCode::kCorrupt);
  getrusage(RUSAGE_SELF, &after);
  EXPECT_LT((after.ru_maxrss - before.ru_maxrss) / 1024.0, 8.0);
}

// An AV1 picture in 4:4:4 (profile 1): valid AV1, but not what a view holds.
std::vector<uint8_t> Av1In444(int w, int h) {
  aom_codec_enc_cfg_t cfg;
  EXPECT_EQ(aom_codec_enc_config_default(aom_codec_av1_cx(), &cfg, AOM_USAGE_ALL_INTRA), AOM_CODEC_OK);
  cfg.g_w = unsigned(w), cfg.g_h = unsigned(h), cfg.g_profile = 1, cfg.g_threads = 1, cfg.g_limit = 1;
  aom_codec_ctx_t enc;
  if (aom_codec_enc_init(&enc, aom_codec_av1_cx(), &cfg, 0) != AOM_CODEC_OK) return {};
  aom_codec_control(&enc, AOME_SET_CPUUSED, 9);
  aom_image_t* img = aom_img_alloc(nullptr, AOM_IMG_FMT_I444, unsigned(w), unsigned(h), 32);
  for (int p = 0; p < 3; ++p)
    for (int y = 0; y < h; ++y) std::memset(img->planes[p] + y * img->stride[p], 90 + 20 * p, size_t(w));
  std::vector<uint8_t> out;
  for (int pass = 0; pass < 2; ++pass) {
    aom_codec_encode(&enc, pass == 0 ? img : nullptr, 0, 1, 0);
    aom_codec_iter_t it = nullptr;
    while (const aom_codec_cx_pkt_t* pkt = aom_codec_get_cx_data(&enc, &it))
      if (pkt->kind == AOM_CODEC_CX_FRAME_PKT) {
        const auto* b = static_cast<const uint8_t*>(pkt->data.frame.buf);
        out.insert(out.end(), b, b + pkt->data.frame.sz);
      }
  }
  aom_img_free(img);
  aom_codec_destroy(&enc);
  return out;
}

TEST(StillImageTest, Av1InAnotherFormatIsRefused) {
  const std::vector<uint8_t> data = Av1In444(64, 48);
  ASSERT_FALSE(data.empty());
  const Status st = DecodeStill(data, kAv1, 64, 48).status();
  EXPECT_EQ(st.code(), StatusCode::kCorrupt);
  EXPECT_NE(st.message().find("4:2:0"), std::string::npos) << st.message();
}

TEST(StillImageTest, Av1WithMoreThanOneFrameIsRefused) {
  // Each picture's data holds one frame: a packet of many small frames
  // would make the decoder decode them all.
  auto a = EncodeStill(Picture(64, 48, 1), 20, StillCodec::kAv1);
  auto b = EncodeStill(Picture(64, 48, 2), 20, StillCodec::kAv1);
  ASSERT_TRUE(a.ok() && b.ok());
  std::vector<uint8_t> two = a.value();
  two.insert(two.end(), b->begin(), b->end());
  EXPECT_EQ(DecodeStill(two, kAv1, 64, 48).status().code(), StatusCode::kCorrupt);
  std::vector<uint8_t> many;
  for (int k = 0; k < 200; ++k) many.insert(many.end(), a->begin(), a->end());
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_EQ(DecodeStill(many, kAv1, 64, 48).status().code(), StatusCode::kCorrupt);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 0.5)
      << "refused before decoding";
  const Image target = Picture(64, 48, 3);
  auto coded = EncodeInter(Picture(64, 48, 4), target, 40);
  ASSERT_TRUE(coded.ok());
  std::vector<uint8_t> frames = coded->frame;
  frames.insert(frames.end(), coded->frame.begin(), coded->frame.end());
  EXPECT_EQ(DecodeInter(coded->setup, frames, Picture(64, 48, 4)).status().code(), StatusCode::kCorrupt);
  EXPECT_TRUE(DecodeInter(coded->setup, coded->frame, Picture(64, 48, 4)).ok());
}

TEST(StillImageTest, TruncatedAndMutatedAv1NeverCrashes) {
  const Image pic = Picture(96, 64, 9);
  auto coded = EncodeStill(pic, 60, StillCodec::kAv1);
  ASSERT_TRUE(coded.ok());
  const std::vector<uint8_t>& good = coded.value();
  int refused = 0, decoded = 0;
  for (size_t n = 0; n < good.size(); n += 1 + good.size() / 40) {
    auto r = DecodeStill(std::vector<uint8_t>(good.begin(), good.begin() + n), kAv1, 96, 64);
    if (r.ok()) {
      ++decoded;
    } else {
      ++refused;
      EXPECT_EQ(r.status().code(), StatusCode::kCorrupt);
    }
  }
  EXPECT_GT(refused, 0) << "a truncated picture must not pass as whole";
  std::mt19937 rng(11);
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<uint8_t> bad = good;
    for (int k = 0; k < 1 + int(rng() % 4); ++k) bad[rng() % bad.size()] ^= uint8_t(1 + rng() % 255);
    auto r = DecodeStill(bad, kAv1, 96, 64);
    if (r.ok()) {
      EXPECT_EQ(r->width, 96);
      EXPECT_EQ(r->height, 64);
    } else {
      EXPECT_EQ(r.status().code(), StatusCode::kCorrupt);
    }
  }
}

// The picture moved right by `dx` pixels (edge replicated).
Image Shifted(const Image& a, int dx) {
  Image b(a.width, a.height);
  for (int y = 0; y < a.height; ++y)
    for (int x = 0; x < a.width; ++x)
      std::memcpy(b.row(y) + 3 * x, a.row(y) + 3 * std::clamp(x - dx, 0, a.width - 1), 3);
  return b;
}

TEST(StillImageTest, ShrinkIsTheRoundedMeanOfEachBlock) {
  // Both sides shrink the picture they hold for a small update: integers
  // only, checked against the definition, partial blocks at odd sides.
  const Image pic = Picture(61, 47, 12);
  for (int scale : {1, 2, 3, 4}) {
    const Image small = Shrink(pic, scale);
    ASSERT_EQ(small.width, ScaledSize(61, scale));
    ASSERT_EQ(small.height, ScaledSize(47, scale));
    for (int y = 0; y < small.height; ++y)
      for (int x = 0; x < small.width; ++x)
        for (int c = 0; c < 3; ++c) {
          int sum = 0, n = 0;
          for (int yy = y * scale; yy < std::min(47, (y + 1) * scale); ++yy)
            for (int xx = x * scale; xx < std::min(61, (x + 1) * scale); ++xx) sum += pic.row(yy)[3 * xx + c], ++n;
          ASSERT_EQ(small.row(y)[3 * x + c], (sum + n / 2) / n) << "scale " << scale << " at " << x << "," << y;
        }
    const Image back = EnlargePicture(small, 61, 47);
    EXPECT_EQ(back.width, 61);
    EXPECT_EQ(back.height, 47);
  }
}

TEST(StillImageTest, InterPictureCostsWhatTheReferenceGotWrong) {
  const Image target = Picture(240, 176, 21);
  const Image near = Shifted(target, 1), far = Picture(240, 176, 22);
  auto same = EncodeInter(target, target, 50);
  auto from_near = EncodeInter(near, target, 50);
  auto from_far = EncodeInter(far, target, 50);
  ASSERT_TRUE(same.ok() && from_near.ok() && from_far.ok()) << from_far.status().message();
  EXPECT_LT(same->frame.size(), from_far->frame.size() / 4) << "an exact reference leaves almost nothing to code";
  EXPECT_LT(from_near->frame.size(), from_far->frame.size());
  EXPECT_EQ(same->setup, from_far->setup) << "the set-up depends on the size alone";
  std::printf("set-up %zu bytes\n", same->setup.size());
  {
    // Whatever the quality: a receiver holding the set-up is not sent it
    // again when the next update comes at another quality.
    auto coarse = EncodeInter(far, target, 10), fine = EncodeInter(far, target, 90);
    ASSERT_TRUE(coarse.ok() && fine.ok());
    EXPECT_EQ(coarse->setup, fine->setup) << "the set-up does not follow the quality";
    EXPECT_EQ(coarse->setup, same->setup);
    EXPECT_LT(coarse->frame.size() * 2, fine->frame.size()) << "the frame does";
    auto a = DecodeInter(coarse->setup, coarse->frame, far), b = DecodeInter(fine->setup, fine->frame, far);
    ASSERT_TRUE(a.ok() && b.ok());
    EXPECT_LT(MeanAbsDiff(b.value(), target), MeanAbsDiff(a.value(), target));
    auto other_size = EncodeInter(Picture(120, 88, 22), Picture(120, 88, 21), 50);
    ASSERT_TRUE(other_size.ok());
    EXPECT_NE(other_size->setup, same->setup);
  }
  for (const auto& [ref, coded] : {std::pair{&near, &from_near.value()}, std::pair{&far, &from_far.value()}}) {
    auto a = DecodeInter(coded->setup, coded->frame, *ref);
    ASSERT_TRUE(a.ok()) << a.status().message();
    auto b = DecodeInter(coded->setup, coded->frame, *ref);
    ASSERT_TRUE(b.ok());
    EXPECT_EQ(a->pixels, b->pixels) << "decoding is exact";
    EXPECT_LT(MeanAbsDiff(a.value(), target), 4.0);
  }
  // The frame means something only against its own reference.
  auto wrong = DecodeInter(from_near->setup, from_near->frame, far);
  ASSERT_TRUE(wrong.ok());
  auto right = DecodeInter(from_near->setup, from_near->frame, near);
  ASSERT_TRUE(right.ok());
  EXPECT_GT(MeanAbsDiff(wrong.value(), right.value()), 5.0);
}

TEST(StillImageTest, InterPicturePredictsFromExtraReferencesToo) {
  // The left half of the target is in the main reference, the right half
  // in an extra one (another stored view): with both, the frame costs far
  // less than from the main reference alone, and it decodes only against
  // the same pictures in the same places.
  auto blocks = [](uint32_t seed) {  // 4x4 blocks of random colours: costly to code from scratch
    Image img(240, 176);
    std::mt19937 rng(seed);
    std::vector<uint8_t> colour(60 * 44 * 3);
    for (uint8_t& v : colour) v = uint8_t(rng() & 255);
    for (int y = 0; y < 176; ++y)
      for (int x = 0; x < 240; ++x)
        for (int c = 0; c < 3; ++c) img.row(y)[3 * x + c] = colour[3 * ((y / 4) * 60 + x / 4) + c];
    return img;
  };
  const Image target = blocks(31), other = blocks(32);
  Image main_ref = target, extra = other;
  for (int y = 0; y < 176; ++y)
    for (int x = 0; x < 240; ++x)
      for (int c = 0; c < 3; ++c) {
        if (x >= 120) main_ref.row(y)[3 * x + c] = other.row(y)[3 * x + c];
        else extra.row(y)[3 * x + c] = other.row(y)[3 * x + c];
        if (x >= 120) extra.row(y)[3 * x + c] = target.row(y)[3 * x + c];
      }
  auto alone = EncodeInter(main_ref, target, 50);
  auto both = EncodeInter(main_ref, target, 50, {extra});
  ASSERT_TRUE(alone.ok() && both.ok()) << both.status().message();
  std::printf("main reference alone %zu bytes, with the extra one %zu\n", alone->frame.size(), both->frame.size());
  EXPECT_LT(both->frame.size(), alone->frame.size() / 4);
  auto right = DecodeInter(both->setup, both->frame, main_ref, {extra});
  ASSERT_TRUE(right.ok()) << right.status().message();
  EXPECT_LT(MeanAbsDiff(right.value(), target), 4.0);
  auto without = DecodeInter(both->setup, both->frame, main_ref);
  ASSERT_TRUE(without.ok());
  EXPECT_GT(MeanAbsDiff(without.value(), right.value()), 5.0) << "the extra reference is what the frame predicts from";
  EXPECT_FALSE(EncodeInter(main_ref, target, 50, {extra, extra}).ok()) << "at most one extra reference";
  EXPECT_FALSE(DecodeInter(both->setup, both->frame, main_ref, {Picture(64, 48, 1)}).ok());
}

TEST(StillImageTest, InterPictureOfAnotherSizeOrBrokenIsRefused) {
  const Image target = Picture(96, 64, 23);
  auto coded = EncodeInter(Shifted(target, 2), target, 40);
  ASSERT_TRUE(coded.ok());
  const Image other_size = Picture(98, 64, 1);
  EXPECT_EQ(DecodeInter(coded->setup, coded->frame, other_size).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(DecodeInter({}, coded->frame, target).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(DecodeInter(coded->setup, {}, target).status().code(), StatusCode::kCorrupt);
  // A keyframe where the inter frame should be, and the setup twice.
  auto still = EncodeStill(target, 50, StillCodec::kAv1);
  ASSERT_TRUE(still.ok());
  for (const auto& frame : {still.value(), coded->setup}) {
    auto r = DecodeInter(coded->setup, frame, target);
    if (r.ok()) {
      EXPECT_EQ(r->width, 96);
    }
  }
  std::mt19937 rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    std::vector<uint8_t> setup = coded->setup, frame = coded->frame;
    std::vector<uint8_t>& victim = trial % 3 == 0 ? setup : frame;
    victim[rng() % victim.size()] ^= uint8_t(1 + rng() % 255);
    auto r = DecodeInter(setup, frame, target);
    if (!r.ok()) {
      EXPECT_EQ(r.status().code(), StatusCode::kCorrupt);
    } else {
      EXPECT_EQ(r->width, 96);
    }
  }
}

TEST(StillImageTest, UpdateWithALargerSequenceInItIsRefusedBeforeDecoding) {
  // Found in review: an update's set-up may hold up to three frames, and the
  // size was read from its first sequence header only; a second one of
  // another size was decoded (a 4096x4096 picture from a few hundred bytes,
  // 8192x8192 took a second and a gigabyte) before the wrong size was
  // refused. The inter frame's own data was not looked at at all. Now every
  // sequence header in either must be the set-up's first, before decoding.
  const Image target = Picture(96, 64, 23);
  auto coded = EncodeInter(Shifted(target, 2), target, 40);
  ASSERT_TRUE(coded.ok());
  ASSERT_TRUE(DecodeInter(coded->setup, coded->frame, target).ok()) << "the honest update decodes";
  Image flat(2048, 2048);
  std::fill(flat.pixels.begin(), flat.pixels.end(), uint8_t(100));
  auto big = EncodeStill(flat, 1, StillCodec::kAv1);
  ASSERT_TRUE(big.ok());
  std::vector<uint8_t> setup = coded->setup;
  setup.insert(setup.end(), big->begin(), big->end());
  std::vector<uint8_t> frame = big.value();
  frame.insert(frame.end(), coded->frame.begin(), coded->frame.end());
  // Refused for the second sequence itself, which is found before decoding
  // (the build before refused them too, but for the size, after decoding).
  for (const auto& [s, f, where] : {std::tuple{setup, coded->frame, "in the set-up"},
                                    std::tuple{coded->setup, big.value(), "as the frame"},
                                    std::tuple{coded->setup, frame, "before the frame"}}) {
    const Status st = DecodeInter(s, f, target).status();
    EXPECT_EQ(st.code(), StatusCode::kCorrupt) << where;
    EXPECT_NE(st.message().find("second AV1 sequence"), std::string::npos) << where << ": " << st.message();
  }
}

}  // namespace
}  // namespace knotcast
