// The codec round trip inside the library: Encoder -> packets (-> .kc) ->
// Decoder. The decoder must show exactly what the encoder's own receiver
// shows, frame by frame, and the warped views must beat a frozen first frame.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <numeric>
#include <random>

#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "knotcast/encoder.h"
#include "knotcast/tracker.h"
#include "synthetic_clip.h"

namespace knotcast {
namespace {

using testing::GroundTruthKnots;
using testing::MatOf;
using testing::SyntheticClip;
using testing::ViewOf;

constexpr int kFrames = 60;

// Golden figures, measured on the default synthetic clip (240x176, 60
// frames) with the encoder's defaults (8 kbit/s): mean luma SSIM and PSNR
// of the decoded frames against the source. The frozen first frame scores
// SSIM 0.259, PSNR 17.1 dB on the same clip. A regression beyond the margin
// fails; an improvement should move the figure up.
constexpr double kGoldenTrackerSsim = 0.742, kGoldenTrackerPsnr = 23.9;
constexpr double kGoldenTruthSsim = 0.755, kGoldenTruthPsnr = 24.1;
constexpr double kGoldenQ90Ssim = 0.846, kGoldenQ90Psnr = 25.1;  // keyframe quality 90, no rate target
constexpr double kSsimMargin = 0.03, kPsnrMargin = 1.0;

const std::vector<cv::Mat>& Frames() {
  static const std::vector<cv::Mat> frames = [] {
    const SyntheticClip clip;
    std::vector<cv::Mat> f;
    for (int t = 0; t < kFrames; ++t) f.push_back(clip.Frame(t));
    return f;
  }();
  return frames;
}

StreamInfo Stream() {
  StreamInfo s;
  s.width = 240;
  s.height = 176;
  s.fps_num = 30;
  s.fps_den = 1;
  return s;
}

double Mse(const cv::Mat& a, const cv::Mat& b) {
  const double n = cv::norm(a, b, cv::NORM_L2SQR);
  return n / (double(a.total()) * a.channels());
}

struct RunResult {
  size_t frames = 0, keyframes = 0;
  uint64_t bytes = 0;
  double ssim = 0, psnr = 0;                // decoded vs source, mean over frames
  double frozen_ssim = 0, frozen_psnr = 0;  // source frame 0 held, vs source
  std::vector<std::vector<uint8_t>> packets;
};

// Encodes `frames` with `source`, decodes every packet as it comes and checks
// the decoder against the encoder's reconstruction, byte for byte.
RunResult EncodeAndDecode(const std::vector<cv::Mat>& frames, KnotSource* source, EncoderConfig config) {
  RunResult out;
  config.stream = Stream();
  auto enc = Encoder::Create(config, source);
  EXPECT_TRUE(enc.ok()) << enc.status().message();
  if (!enc.ok()) return out;
  auto dec = Decoder::Create(Stream());
  EXPECT_TRUE(dec.ok()) << dec.status().message();
  if (!dec.ok()) return out;
  EXPECT_FALSE(dec.value()->has_view());
  for (size_t t = 0; t < frames.size(); ++t) {
    auto e = enc.value()->Encode(ViewOf(frames[t]));
    EXPECT_TRUE(e.ok()) << "frame " << t << ": " << e.status().message();
    if (!e.ok()) return out;
    if (t == 0) {
      EXPECT_EQ(e->keyframe, KeyframeReason::kFirst);
    }
    out.keyframes += e->keyframe != KeyframeReason::kNone;
    out.bytes += FramedPacketSize(e->packet.size());
    const Status st = dec.value()->Decode(e->packet.data(), e->packet.size());
    EXPECT_TRUE(st.ok()) << "frame " << t << ": " << st.message();
    EXPECT_TRUE(dec.value()->has_view());
    const Image& pic = dec.value()->picture();
    const Image& rec = enc.value()->reconstruction();
    EXPECT_EQ(pic.width, 240);
    EXPECT_EQ(pic.height, 176);
    EXPECT_TRUE(pic.pixels == rec.pixels) << "frame " << t << ": the decoder differs from the encoder's reconstruction";
    if (::testing::Test::HasFailure()) return out;
    const cv::Mat shown = MatOf(pic);
    out.ssim += testing::Ssim(shown, frames[t]);
    out.psnr += Mse(shown, frames[t]);
    out.frozen_ssim += testing::Ssim(frames[0], frames[t]);
    out.frozen_psnr += Mse(frames[0], frames[t]);
    out.packets.push_back(e->packet);
    ++out.frames;
  }
  const double n = double(out.frames);
  out.ssim /= n, out.frozen_ssim /= n;
  // PSNR of the mean squared error over the whole clip (a mean of per-frame
  // PSNRs would be dominated by the identical frame 0 of the frozen baseline).
  out.psnr = 10 * std::log10(255.0 * 255.0 / (out.psnr / n));
  out.frozen_psnr = 10 * std::log10(255.0 * 255.0 / (out.frozen_psnr / n));
  return out;
}

void Report(const char* name, const RunResult& r) {
  std::printf("%s: %zu frames, %zu keyframes, %.2f kbit/s, SSIM %.4f PSNR %.2f dB; frozen first frame SSIM %.4f PSNR %.2f dB\n",
              name, r.frames, r.keyframes, r.bytes * 8.0 / (r.frames / 30.0) / 1000.0, r.ssim, r.psnr, r.frozen_ssim,
              r.frozen_psnr);
  ::testing::Test::RecordProperty(std::string(name) + "_ssim", std::to_string(r.ssim));
  ::testing::Test::RecordProperty(std::string(name) + "_psnr", std::to_string(r.psnr));
}

TEST(RoundTripTest, TrackerSourceDecoderMatchesEncoder) {
  TrackerConfig tc;
  tc.detect_face = false;
  auto tracker = Tracker::Create(tc);
  ASSERT_TRUE(tracker.ok());
  const RunResult r = EncodeAndDecode(Frames(), tracker->get(), EncoderConfig{});
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.frames, size_t(kFrames));
  Report("tracker", r);
  EXPECT_GT(r.ssim, r.frozen_ssim + 0.1) << "the warped view should beat a frozen first frame clearly";
  EXPECT_GT(r.psnr, r.frozen_psnr + 3.0);
  EXPECT_GE(r.ssim, kGoldenTrackerSsim - kSsimMargin) << "golden figure";
  EXPECT_GE(r.psnr, kGoldenTrackerPsnr - kPsnrMargin) << "golden figure";
  // The stream keeps to its budget roughly (8 kbit/s, keyframe included).
  EXPECT_LT(r.bytes * 8.0 / (kFrames / 30.0) / 1000.0, 8.0 * 1.5);
}

TEST(RoundTripTest, GroundTruthSourceDecoderMatchesEncoder) {
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  const RunResult r = EncodeAndDecode(Frames(), &truth, EncoderConfig{});
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.frames, size_t(kFrames));
  Report("ground-truth", r);
  EXPECT_GT(r.ssim, r.frozen_ssim + 0.1);
  EXPECT_GT(r.psnr, r.frozen_psnr + 3.0);
  EXPECT_GE(r.ssim, kGoldenTruthSsim - kSsimMargin) << "golden figure";
  EXPECT_GE(r.psnr, kGoldenTruthPsnr - kPsnrMargin) << "golden figure";
}

TEST(RoundTripTest, FixedQualityThroughContainerFile) {
  // Fixed keyframe quality, the packets through a real .kc file and back.
  TrackerConfig tc;
  tc.detect_face = false;
  auto tracker = Tracker::Create(tc);
  ASSERT_TRUE(tracker.ok());
  EncoderConfig ec;
  ec.target_kbps = 0;
  ec.keyframe_quality = 90;
  const RunResult r = EncodeAndDecode(Frames(), tracker->get(), ec);
  ASSERT_FALSE(HasFailure());
  Report("fixed-q90", r);
  EXPECT_GT(r.ssim, r.frozen_ssim + 0.2);
  EXPECT_GE(r.ssim, kGoldenQ90Ssim - kSsimMargin) << "golden figure";
  EXPECT_GE(r.psnr, kGoldenQ90Psnr - kPsnrMargin) << "golden figure";

  char tmpl[] = "/tmp/knotcast_roundtrip_XXXXXX";
  ASSERT_NE(mkdtemp(tmpl), nullptr);
  const std::string dir = tmpl, path = dir + "/clip.kc";
  auto w = ContainerWriter::Create(path, Stream());
  ASSERT_TRUE(w.ok());
  for (const auto& p : r.packets) ASSERT_TRUE(w.value()->Append(p).ok());
  ASSERT_TRUE(w.value()->Finish().ok());
  auto reader = ContainerReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status().message();
  EXPECT_EQ(reader.value()->stream().frame_count, uint32_t(kFrames));
  auto dec = Decoder::Create(reader.value()->stream());
  ASSERT_TRUE(dec.ok());
  // A second decoder fed the packets kept in memory must agree with the file's.
  auto ref = Decoder::Create(Stream());
  ASSERT_TRUE(ref.ok());
  std::vector<uint8_t> p;
  size_t n = 0;
  for (;;) {
    auto more = reader.value()->Next(&p);
    ASSERT_TRUE(more.ok()) << more.status().message();
    if (!more.value()) break;
    ASSERT_LT(n, r.packets.size());
    EXPECT_EQ(p, r.packets[n]);
    ASSERT_TRUE(dec.value()->Decode(p.data(), p.size()).ok());
    ASSERT_TRUE(ref.value()->Decode(r.packets[n].data(), r.packets[n].size()).ok());
    ASSERT_EQ(dec.value()->picture().pixels, ref.value()->picture().pixels) << "frame " << n;
    ++n;
  }
  EXPECT_EQ(n, size_t(kFrames));
  std::filesystem::remove_all(dir);
}

TEST(RoundTripTest, SceneCutKeyframeAndLossRecovery) {
  // Clip A then clip B: a cut at frame 30 that must become a keyframe. A
  // decoder that loses a parameter packet conceals and drifts from the
  // encoder, then is back in step from the keyframe on.
  const SyntheticClip a;
  testing::ClipConfig cb;
  cb.seed = 99;
  const SyntheticClip b(cb);
  std::vector<cv::Mat> frames;
  for (int t = 0; t < 30; ++t) frames.push_back(a.Frame(t));
  for (int t = 0; t < 20; ++t) frames.push_back(b.Frame(t));
  TrackerConfig tc;
  tc.detect_face = false;
  auto tracker = Tracker::Create(tc);
  ASSERT_TRUE(tracker.ok());
  EncoderConfig ec;
  ec.stream = Stream();
  auto enc = Encoder::Create(ec, tracker->get());
  ASSERT_TRUE(enc.ok());
  auto dec = Decoder::Create(Stream());
  ASSERT_TRUE(dec.ok());
  bool differed = false;
  for (size_t t = 0; t < frames.size(); ++t) {
    auto e = enc.value()->Encode(ViewOf(frames[t]));
    ASSERT_TRUE(e.ok()) << e.status().message();
    if (t == 30) {
      EXPECT_NE(e->keyframe, KeyframeReason::kNone) << "the cut is not a keyframe";
    } else if (t > 0 && t < 30) {
      EXPECT_EQ(e->keyframe, KeyframeReason::kNone) << "frame " << t;
    }
    if (t == 12) {
      const Image before = dec.value()->picture();
      dec.value()->DecodeLost();
      EXPECT_EQ(dec.value()->picture().pixels, before.pixels) << "a lost frame holds the picture";
      continue;
    }
    ASSERT_TRUE(dec.value()->Decode(e->packet.data(), e->packet.size()).ok()) << "frame " << t;
    const bool same = dec.value()->picture().pixels == enc.value()->reconstruction().pixels;
    if (t > 12 && t < 30) differed |= !same;
    if (t >= 30) {
      ASSERT_TRUE(same) << "frame " << t << ": not back in step after the keyframe";
    }
  }
  EXPECT_TRUE(differed) << "losing a moving frame's packet should show until the next keyframe";
}

TEST(RoundTripTest, CorruptPacketsAreConcealed) {
  // Garbage in place of a packet is an error, concealed like a loss; the
  // decoder keeps working and never shows a picture of the wrong size.
  TrackerConfig tc;
  tc.detect_face = false;
  auto tracker = Tracker::Create(tc);
  ASSERT_TRUE(tracker.ok());
  EncoderConfig ec;
  ec.stream = Stream();
  auto enc = Encoder::Create(ec, tracker->get());
  ASSERT_TRUE(enc.ok());
  auto dec = Decoder::Create(Stream());
  ASSERT_TRUE(dec.ok());
  // Before any keyframe a parameter packet is refused.
  auto e0 = enc.value()->Encode(ViewOf(Frames()[0]));
  ASSERT_TRUE(e0.ok());
  auto e1 = enc.value()->Encode(ViewOf(Frames()[1]));
  ASSERT_TRUE(e1.ok());
  EXPECT_FALSE(dec.value()->Decode(e1->packet.data(), e1->packet.size()).ok());
  EXPECT_FALSE(dec.value()->has_view());
  ASSERT_TRUE(dec.value()->Decode(e0->packet.data(), e0->packet.size()).ok());
  std::mt19937 rng(1);
  for (int i = 0; i < 500; ++i) {
    std::vector<uint8_t> junk(rng() % 40);
    for (uint8_t& v : junk) v = static_cast<uint8_t>(rng());
    if (i % 3 == 0 && !junk.empty()) junk[0] = 0x12;  // field 2 (params), length-delimited
    if (i % 3 == 0 && junk.size() > 1) junk[1] = static_cast<uint8_t>(junk.size() - 2);
    (void)dec.value()->Decode(junk.data(), junk.size());
    ASSERT_EQ(dec.value()->picture().width, 240);
    ASSERT_EQ(dec.value()->picture().pixels.size(), 240u * 176 * 3);
  }
  EXPECT_FALSE(dec.value()->Decode(nullptr, 0).ok()) << "an empty packet is not a frame";
}

}  // namespace
}  // namespace knotcast
