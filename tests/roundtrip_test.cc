// The codec round trip inside the library: Encoder -> packets (-> .kc) ->
// Decoder. The decoder must show exactly what the encoder's own receiver
// shows, frame by frame, and the warped views must beat a frozen first frame.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <limits>
#include <numeric>
#include <random>

#include <opencv2/imgproc.hpp>

#include "knotcast.pb.h"
#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "knotcast/encoder.h"
#include "knotcast/tracker.h"
#include "receiver_state.h"
#include "synthetic_clip.h"

namespace knotcast {
namespace {

using demo::ClipConfig;
using demo::GroundTruthKnots;
using demo::MatOf;
using demo::MeanAbsDiff;
using demo::SyntheticClip;
using demo::ViewOf;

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

// The knots a receiver warps to, in pixels, are its 1/8-pixel knots over 8.
void ExpectPixelKnotsAreEighths(const ReceiverState& rs, size_t frame) {
  const auto& knots = rs.knots();
  const auto& knots_px = rs.knots_px();
  EXPECT_EQ(knots_px.size(), knots.size()) << "frame " << frame;
  for (size_t i = 0; i < knots.size() && i < knots_px.size(); ++i)
    EXPECT_TRUE(knots_px[i].x == knots[i].x / 8.f && knots_px[i].y == knots[i].y / 8.f)
        << "frame " << frame << " knot " << i;
}

struct RunResult {
  size_t frames = 0, keyframes = 0, updates = 0, switches = 0;
  uint64_t bytes = 0, param_bytes = 0;  // all records; knot packets (not keyframes, not view updates)
  std::vector<size_t> update_sizes, refresh_sizes;  // of each view update, each refresh keyframe
  std::vector<size_t> update_frames;                // the frame of each view update
  double ssim = 0, psnr = 0;                // decoded vs source, mean over frames
  double frozen_ssim = 0, frozen_psnr = 0;  // source frame 0 held, vs source
  std::vector<std::vector<uint8_t>> packets;
  size_t compared = 0;  // times the decoder was compared with the reconstruction
};

// Encodes `frames` with `source` and decodes every record as it comes out.
// With a packet interval N the encoder returns the records of up to N frames
// at once; its reconstruction() is what a decoder shows after the last of
// them, so the decoder is compared with it, byte for byte, after every batch
// (with N = 1: after every frame).
// With `decoded`, every decoded picture is kept there too.
RunResult EncodeAndDecode(const std::vector<cv::Mat>& frames, KnotSource* source, EncoderConfig config,
                          WarpKind warp = WarpKind::kMesh, std::vector<cv::Mat>* decoded = nullptr) {
  RunResult out;
  const uint32_t view_memory = config.stream.view_memory;  // what a test may set in the stream
  config.stream = Stream();
  if (!frames.empty()) config.stream.width = frames[0].cols, config.stream.height = frames[0].rows;
  config.stream.warp = warp;
  config.stream.view_memory = view_memory;
  auto enc = Encoder::Create(config, source);
  EXPECT_TRUE(enc.ok()) << enc.status().message();
  if (!enc.ok()) return out;
  auto dec = Decoder::Create(config.stream);
  EXPECT_TRUE(dec.ok()) << dec.status().message();
  if (!dec.ok()) return out;
  EXPECT_FALSE(dec.value()->has_view());
  // What the decoder holds, to check that the knots it warps to in pixels
  // are its 1/8-pixel knots on every frame (spans, updates, switches).
  ReceiverState mirror(config.stream, DecoderConfig{});
  RecordFraming framing;
  auto take = [&](const Result<std::vector<EncodedFrame>>& batch) {
    EXPECT_TRUE(batch.ok()) << "after frame " << out.frames << ": " << batch.status().message();
    if (!batch.ok()) return false;
    for (const EncodedFrame& e : batch.value()) {
      const size_t t = out.frames;
      EXPECT_LT(t, frames.size()) << "more records than frames";
      if (t >= frames.size()) return false;
      if (t == 0) {
        EXPECT_EQ(e.keyframe, KeyframeReason::kFirst);
      }
      out.keyframes += e.keyframe != KeyframeReason::kNone;
      const size_t framed = framing.Add(e.packet);
      out.bytes += framed;
      if (e.keyframe == KeyframeReason::kNone && !e.view_update) out.param_bytes += framed;
      if (e.view_update) ++out.updates, out.update_sizes.push_back(framed), out.update_frames.push_back(t);
      out.switches += e.view_switch;
      if (e.keyframe == KeyframeReason::kRefresh) out.refresh_sizes.push_back(framed);
      const Status st = dec.value()->Decode(e.packet.data(), e.packet.size());
      EXPECT_TRUE(st.ok()) << "frame " << t << ": " << st.message();
      EXPECT_TRUE(dec.value()->has_view());
      EXPECT_TRUE(mirror.Apply(e.packet.data(), e.packet.size()).ok()) << "frame " << t;
      ExpectPixelKnotsAreEighths(mirror, t);
      const Image& pic = dec.value()->picture();
      EXPECT_EQ(pic.width, frames[t].cols);
      EXPECT_EQ(pic.height, frames[t].rows);
      if (::testing::Test::HasFailure()) return false;
      const cv::Mat shown = MatOf(pic);
      out.ssim += demo::Ssim(shown, frames[t]);
      out.psnr += Mse(shown, frames[t]);
      out.frozen_ssim += demo::Ssim(frames[0], frames[t]);
      out.frozen_psnr += Mse(frames[0], frames[t]);
      out.packets.push_back(e.packet);
      if (decoded) decoded->push_back(shown.clone());
      ++out.frames;
    }
    if (!batch->empty()) {
      ++out.compared;
      EXPECT_TRUE(dec.value()->picture().pixels == enc.value()->reconstruction().pixels)
          << "frame " << out.frames - 1 << ": the decoder differs from the encoder's reconstruction";
    }
    return !::testing::Test::HasFailure();
  };
  for (size_t t = 0; t < frames.size(); ++t)
    if (!take(enc.value()->Encode(ViewOf(frames[t])))) return out;
  if (!take(enc.value()->Flush())) return out;
  const double n = double(out.frames);
  out.ssim /= n, out.frozen_ssim /= n;
  // PSNR of the mean squared error over the whole clip (a mean of per-frame
  // PSNRs would be dominated by the identical frame 0 of the frozen baseline).
  out.psnr = 10 * std::log10(255.0 * 255.0 / (out.psnr / n));
  out.frozen_psnr = 10 * std::log10(255.0 * 255.0 / (out.frozen_psnr / n));
  return out;
}

// The records of one call, which must be exactly one (packet interval 1).
EncodedFrame Single(const Result<std::vector<EncodedFrame>>& batch) {
  EXPECT_TRUE(batch.ok()) << batch.status().message();
  if (!batch.ok()) return {};
  EXPECT_EQ(batch->size(), 1u);
  return batch->empty() ? EncodedFrame{} : batch->front();
}

void Report(const char* name, const RunResult& r) {
  std::printf("%s: %zu frames, %zu keyframes, %.2f kbit/s, SSIM %.4f PSNR %.2f dB; frozen first frame SSIM %.4f PSNR %.2f dB\n",
              name, r.frames, r.keyframes, r.bytes * 8.0 / (r.frames / 30.0) / 1000.0, r.ssim, r.psnr, r.frozen_ssim,
              r.frozen_psnr);
  ::testing::Test::RecordProperty(std::string(name) + "_ssim", std::to_string(r.ssim));
  ::testing::Test::RecordProperty(std::string(name) + "_psnr", std::to_string(r.psnr));
}

// The tracker the round trips use: no face detection, default otherwise; null on failure.
std::unique_ptr<Tracker> PlainTracker() {
  TrackerConfig tc;
  tc.detect_face = false;
  auto t = Tracker::Create(tc);
  return t.ok() ? std::move(t.value()) : nullptr;
}

// Fixed-quality keyframes (quality 60) and knots every second frame: only
// what a test changes differs between its runs.
EncoderConfig FixedQualityConfig() {
  EncoderConfig ec;
  ec.target_kbps = 0;
  ec.keyframe_quality = 60;
  ec.packet_interval = 2;
  return ec;
}


// EncodeAndDecode with a fresh PlainTracker.
RunResult TrackAndRoundTrip(const std::vector<cv::Mat>& frames, const EncoderConfig& ec) {
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  EXPECT_TRUE(tracker);
  return tracker ? EncodeAndDecode(frames, tracker.get(), ec) : RunResult{};
}

// TrackAndRoundTrip of `frames` with FixedQualityConfig() as `tweak` changes it.
RunResult FixedQualityRun(const std::vector<cv::Mat>& frames, const std::function<void(EncoderConfig*)>& tweak) {
  EncoderConfig ec = FixedQualityConfig();
  tweak(&ec);
  return TrackAndRoundTrip(frames, ec);
}

TEST(RoundTripTest, TrackerSourceDecoderMatchesEncoder) {
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  ASSERT_TRUE(tracker);
  const RunResult r = EncodeAndDecode(Frames(), tracker.get(), EncoderConfig{});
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

TEST(RoundTripTest, ThinPlateSplineWarpMatchesEncoderAndMeshQuality) {
  const SyntheticClip clip;
  GroundTruthKnots truth_mesh(&clip), truth_tps(&clip);
  const RunResult mesh = EncodeAndDecode(Frames(), &truth_mesh, EncoderConfig{});
  const RunResult tps = EncodeAndDecode(Frames(), &truth_tps, EncoderConfig{}, WarpKind::kThinPlateSpline);
  ASSERT_FALSE(HasFailure());
  Report("mesh", mesh);
  Report("tps", tps);
  EXPECT_EQ(tps.frames, size_t(kFrames));
  EXPECT_GT(tps.ssim, tps.frozen_ssim + 0.1);
  EXPECT_GT(tps.ssim, mesh.ssim - 0.02) << "the spline should be about as good as the mesh";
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

// Passes another source's knots on and keeps the last set.
class RecordingSource : public KnotSource {
 public:
  explicit RecordingSource(KnotSource* inner) : inner_(inner) {}
  Result<KnotSet> Track(const FrameView& f) override { return Keep(inner_->Track(f)); }
  Result<KnotSet> Reseed(const FrameView& f) override { return Keep(inner_->Reseed(f)); }
  const KnotSet& last() const { return last_; }

 private:
  Result<KnotSet> Keep(Result<KnotSet> r) {
    if (r.ok()) last_ = r.value();
    return r;
  }
  KnotSource* inner_;
  KnotSet last_;
};

TEST(RoundTripTest, DecoderReportsTheKnotsItShows) {
  // What an application driving an avatar reads: the decoded knots, within
  // the quantiser of the ones the encoder was given, and where they were in
  // the view.
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  RecordingSource source(&truth);
  EncoderConfig ec;
  ec.packet_interval = 1;
  ec.knot_rd_lambda = 0;
  ec.stream = Stream();
  auto enc = Encoder::Create(ec, &source);
  ASSERT_TRUE(enc.ok()) << enc.status().message();
  auto dec = Decoder::Create(ec.stream);
  ASSERT_TRUE(dec.ok());
  EXPECT_TRUE(dec.value()->knots().now.empty());
  EXPECT_TRUE(dec.value()->view_picture().empty());
  std::vector<Knot> first_view;
  uint32_t family = 0;
  for (int t = 0; t < 20; ++t) {
    const cv::Mat& f = Frames()[t];
    auto batch = enc.value()->Encode(FrameView{f.data, f.cols, f.rows, std::ptrdiff_t(f.step)});
    ASSERT_TRUE(batch.ok()) << batch.status().message();
    for (const EncodedFrame& e : batch.value()) ASSERT_TRUE(dec.value()->Decode(e.packet.data(), e.packet.size()).ok());
    const DecodedKnots k = dec.value()->knots();
    ASSERT_EQ(k.now.size(), source.last().knots.size());
    ASSERT_EQ(k.in_view.size(), k.now.size());
    EXPECT_EQ(dec.value()->view_picture().width, 240);
    if (t == 0) first_view = k.in_view, family = k.family;
    EXPECT_EQ(k.family, family);  // no keyframe since
    // The stream keeps its own knot order: each decoded knot near one given.
    double worst = 0;
    for (const Knot& d : k.now) {
      double nearest = 1e9;
      for (const Knot& g : source.last().knots) nearest = std::min(nearest, double(std::hypot(d.x - g.x, d.y - g.y)));
      worst = std::max(worst, nearest);
    }
    EXPECT_LT(worst, 1.0) << "frame " << t;
  }
  double moved = 0;
  for (size_t i = 0; i < first_view.size(); ++i)
    moved = std::max(moved, double(std::hypot(dec.value()->knots().now[i].x - first_view[i].x,
                                              dec.value()->knots().now[i].y - first_view[i].y)));
  EXPECT_GT(moved, 2.0);  // the clip moves: now and in_view differ
}

TEST(RoundTripTest, EveryFrameMatchesWithPacketInterval1) {
  // Knots in every frame: one record per Encode() call, and the decoder
  // compared with the encoder after every single frame.
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  ASSERT_TRUE(tracker);
  EncoderConfig ec;
  ec.packet_interval = 1;
  const RunResult r = EncodeAndDecode(Frames(), tracker.get(), ec);
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.frames, size_t(kFrames));
  EXPECT_EQ(r.compared, size_t(kFrames));
  Report("interval-1", r);
  EXPECT_GT(r.ssim, r.frozen_ssim + 0.1);
}

TEST(RoundTripTest, KnotChoiceByRateDistortion) {
  // Choosing each knot's step by its triangles' error plus lambda x bits,
  // against coding the tracker's knots as they are (lambda 0): at the
  // default lambda no worse a picture, and the larger lambda, the fewer
  // parameter bytes. Fixed-quality keyframes, so only the knots differ.
  // One pass: the choice itself (the passes after it are the next test's).
  auto run = [](double lambda) {
    EncoderConfig ec = FixedQualityConfig();
    ec.knot_rd_lambda = lambda;
    ec.knot_search_passes = 1;
    return TrackAndRoundTrip(Frames(), ec);
  };
  const RunResult plain = run(0), chosen = run(EncoderConfig{}.knot_rd_lambda), cheap = run(1000);
  ASSERT_FALSE(HasFailure());
  Report("knots-as-tracked", plain);
  Report("knots-chosen", chosen);
  Report("knots-cheap", cheap);
  std::printf("parameter bytes: %llu as tracked, %llu chosen, %llu at lambda 1000\n",
              (unsigned long long)plain.param_bytes, (unsigned long long)chosen.param_bytes,
              (unsigned long long)cheap.param_bytes);
  EXPECT_EQ(plain.keyframes, chosen.keyframes);
  EXPECT_GE(chosen.ssim, plain.ssim - 0.002);
  EXPECT_LT(cheap.param_bytes, chosen.param_bytes);
  EXPECT_LT(cheap.param_bytes, plain.param_bytes * 0.9);
}

TEST(RoundTripTest, KnotBitCeilingHoldsTheKnotsUnderIt) {
  // EncoderConfig::knot_bits_per_frame: with a ceiling well under what the
  // knots cost at lambda 300, they cost about the ceiling (on this 2-second
  // clip the first packets, before the weight has risen, leave the mean up
  // to 30 % over it); with one far above, the weight never rises and the
  // stream is the same byte for byte. Fixed-quality keyframes, a knot every
  // other frame, one pass.
  auto run = [](double ceiling, double known_length_s = 0) {
    EncoderConfig ec = FixedQualityConfig();
    ec.knot_rd_lambda = 300;
    ec.knot_search_passes = 1;
    ec.knot_bits_per_frame = ceiling;
    ec.expected_duration_s = known_length_s;
    return TrackAndRoundTrip(Frames(), ec);
  };
  auto bits_per_frame = [](const RunResult& r) {
    return 8.0 * double(r.param_bytes) / double(r.frames - r.keyframes - r.updates);
  };
  const RunResult free = run(0);
  ASSERT_FALSE(HasFailure());
  const double cost = bits_per_frame(free);
  const RunResult held = run(0.6 * cost), above = run(1e5);
  // A file's length known: the packets after an overrun aim under the
  // ceiling. (Near it: far under, the weight rises as fast as it may either way.)
  const RunResult near = run(0.85 * cost), file = run(0.85 * cost, double(Frames().size()) / Stream().fps());
  ASSERT_FALSE(HasFailure());
  Report("knot-bits-free", free);
  Report("knot-bits-held", held);
  std::printf("knot bits a frame: %.1f free, %.1f under a ceiling of %.1f; %.1f under %.1f, %.1f with the length known\n",
              cost, bits_per_frame(held), 0.6 * cost, bits_per_frame(near), 0.85 * cost, bits_per_frame(file));
  EXPECT_LT(bits_per_frame(file), bits_per_frame(near));
  EXPECT_LE(bits_per_frame(file), 0.85 * cost * 1.05);
  EXPECT_EQ(free.keyframes, held.keyframes);
  EXPECT_LE(bits_per_frame(held), 0.6 * cost * 1.3);
  EXPECT_LT(bits_per_frame(held), 0.8 * cost);
  EXPECT_GT(held.ssim, free.frozen_ssim);  // the knots still move
  EXPECT_EQ(above.packets, free.packets);
  EncoderConfig bad = FixedQualityConfig();
  bad.stream = Stream();
  bad.knot_bits_per_frame = -1;
  const std::unique_ptr<Tracker> source = PlainTracker();
  ASSERT_TRUE(source);
  EXPECT_EQ(Encoder::Create(bad, source.get()).status().code(), StatusCode::kInvalidArgument);
}

// The clip's true knots in a copy of it scaled `factor` times (pixel
// centres kept where they were in the picture).
class ScaledTruth : public KnotSource {
 public:
  ScaledTruth(const SyntheticClip* clip, int factor) : truth_(clip), clip_(clip), factor_(factor) {}
  Result<KnotSet> Track(const FrameView& frame) override { return Scaled(truth_.Track(Small(frame))); }
  Result<KnotSet> Reseed(const FrameView& frame) override { return Scaled(truth_.Reseed(Small(frame))); }

 private:
  // The truth reads only the frame's size: the clip's own.
  FrameView Small(const FrameView& frame) const {
    FrameView v = frame;
    v.width = clip_->width(), v.height = clip_->height();
    return v;
  }
  Result<KnotSet> Scaled(Result<KnotSet> s) const {
    if (!s.ok()) return s;
    for (Knot& k : s->knots) k = Knot{(k.x + 0.5f) * factor_ - 0.5f, (k.y + 0.5f) * factor_ - 0.5f};
    return s;
  }
  GroundTruthKnots truth_;
  const SyntheticClip* clip_;
  int factor_;
};

TEST(RoundTripTest, KnotWeightIsTheSameAtEverySize) {
  // knot_rd_lambda weighs a bit against a share of the picture, not against
  // a count of samples: the same clip at 240x176 and scaled to 720x528 (a
  // sample every 5 pixels there) spends about the same on its knots (46.2
  // and 47.4 bits a frame). When the samples counted alone it spent a
  // quarter less at 720x528 (35.0), and the knots held where they should
  // have moved. True knots, fixed-quality keyframes, one pass.
  const SyntheticClip clip;
  std::vector<cv::Mat> large;
  for (const cv::Mat& f : Frames()) {
    large.emplace_back();
    cv::resize(f, large.back(), cv::Size(), 3, 3, cv::INTER_CUBIC);
  }
  auto run = [&](const std::vector<cv::Mat>& frames, int factor) {
    EncoderConfig ec = FixedQualityConfig();
    ec.knot_search_passes = 1;
    ec.knot_rd_lambda = 1000;  // where the weight decides much: many knots held
    ScaledTruth truth(&clip, factor);
    return EncodeAndDecode(frames, &truth, ec);
  };
  const RunResult small = run(Frames(), 1), big = run(large, 3);
  ASSERT_FALSE(HasFailure());
  auto bits_per_frame = [](const RunResult& r) {
    return 8.0 * double(r.param_bytes) / double(r.frames - r.keyframes - r.updates);
  };
  std::printf("knot bits a frame: %.1f at 240x176, %.1f at 720x528; SSIM %.4f and %.4f\n", bits_per_frame(small),
              bits_per_frame(big), small.ssim, big.ssim);
  EXPECT_EQ(small.keyframes, big.keyframes);
  EXPECT_GT(bits_per_frame(big), 0.9 * bits_per_frame(small));
  EXPECT_LT(bits_per_frame(big), 1.12 * bits_per_frame(small));
}

// The clip's true knots, those seeded on the left half of the picture
// flagged as the face's (KnotSet::on_face).
class LeftIsFace : public KnotSource {
 public:
  explicit LeftIsFace(const SyntheticClip* clip) : truth_(clip), width_(clip->width()) {}
  Result<KnotSet> Track(const FrameView& frame) override { return Flag(truth_.Track(frame), false); }
  Result<KnotSet> Reseed(const FrameView& frame) override { return Flag(truth_.Reseed(frame), true); }

 private:
  Result<KnotSet> Flag(Result<KnotSet> s, bool seeded) {
    if (!s.ok()) return s;
    if (seeded || flags_.size() != s->knots.size()) {
      flags_.clear();
      for (const Knot& k : s->knots) flags_.push_back(k.x < width_ / 2.0);
    }
    s->on_face = flags_;
    return s;
  }
  GroundTruthKnots truth_;
  int width_;
  std::vector<uint8_t> flags_;
};

TEST(RoundTripTest, FaceWeightPutsTheFacesKnotsBetter) {
  // EncoderConfig::face_weight: with the error of the knots seeded on the
  // "face" (here the left half) counted 4 times, those knots are placed
  // better and the left half of the picture comes much nearer the source
  // (mean absolute error 8.12 -> 7.47), the right half hardly (7.53 ->
  // 7.48: the triangles across the middle share both halves' knots). True
  // knots, fixed-quality keyframes, a heavy weight on the bits (where the
  // choice decides much), one pass.
  const SyntheticClip clip;
  auto run = [&](double face_weight, std::vector<cv::Mat>* decoded) {
    EncoderConfig ec = FixedQualityConfig();
    ec.knot_search_passes = 1;
    ec.knot_rd_lambda = 3000;
    ec.face_weight = face_weight;
    LeftIsFace source(&clip);
    return EncodeAndDecode(Frames(), &source, ec, WarpKind::kMesh, decoded);
  };
  std::vector<cv::Mat> alike, weighed;
  const RunResult a = run(1, &alike), w = run(4, &weighed);
  ASSERT_FALSE(HasFailure());
  ASSERT_EQ(alike.size(), Frames().size());
  ASSERT_EQ(weighed.size(), Frames().size());
  // Mean absolute error of a half, over the frames.
  auto half_error = [&](const std::vector<cv::Mat>& shown, bool left) {
    const int w2 = Frames()[0].cols / 2;
    const cv::Rect r = left ? cv::Rect(0, 0, w2, Frames()[0].rows) : cv::Rect(w2, 0, w2, Frames()[0].rows);
    double sum = 0;
    for (size_t t = 0; t < shown.size(); ++t) sum += cv::norm(shown[t](r), Frames()[t](r), cv::NORM_L1) / (r.area() * 3.0);
    return sum / shown.size();
  };
  const double left_alike = half_error(alike, true), left_weighed = half_error(weighed, true);
  const double right_alike = half_error(alike, false), right_weighed = half_error(weighed, false);
  std::printf("left half error %.3f -> %.3f, right half %.3f -> %.3f; parameter bytes %llu -> %llu\n", left_alike,
              left_weighed, right_alike, right_weighed, (unsigned long long)a.param_bytes,
              (unsigned long long)w.param_bytes);
  EXPECT_EQ(a.keyframes, w.keyframes);
  EXPECT_LT(left_weighed, left_alike - 0.3);
  EXPECT_GT(left_alike - left_weighed, 3 * (right_alike - right_weighed));
  EXPECT_GT(w.param_bytes, a.param_bytes);  // the face's knots take more bits
  EncoderConfig bad = FixedQualityConfig();
  bad.stream = Stream();
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  ASSERT_TRUE(tracker);
  for (double weight : {0.5, 17.0, std::nan("")}) {
    bad.face_weight = weight;
    EXPECT_EQ(Encoder::Create(bad, tracker.get()).status().code(), StatusCode::kInvalidArgument) << weight;
  }
}

TEST(RoundTripTest, KnotSearchFitsTheViewBetter) {
  // Passes of the knots' choice after the first (each knot a step further or
  // back where its triangles changed): the search the first pass alone
  // stops short of. Fixed-quality keyframes, so only the knots differ: a
  // lower error of the warped picture against the frame, at no more than a
  // few more parameter bytes (their bits are in the cost): a better picture.
  auto run = [](int passes) {
    EncoderConfig ec = FixedQualityConfig();
    ec.knot_search_passes = passes;
    return TrackAndRoundTrip(Frames(), ec);
  };
  const RunResult one = run(1), searched = run(4);
  ASSERT_FALSE(HasFailure());
  Report("knot-search-1", one);
  Report("knot-search-4", searched);
  std::printf("PSNR %.3f dB with one pass, %.3f with four; parameter bytes %llu and %llu\n", one.psnr,
              searched.psnr, (unsigned long long)one.param_bytes, (unsigned long long)searched.param_bytes);
  EXPECT_EQ(one.keyframes, searched.keyframes);
  EXPECT_GT(searched.psnr, one.psnr);
  EXPECT_GE(searched.ssim, one.ssim);
}

// A clip that keeps the rate control busy: a steady pan and a bump moving
// through it, `frames` long at 30 fps.
ClipConfig MovingClip(int frames) {
  ClipConfig cc;
  cc.frames = frames;
  cc.shift_x = 12;
  cc.bump_amplitude = 5;
  return cc;
}

TEST(RoundTripTest, RateControlMeetsTheTargetOverTenSeconds) {
  // A 10-second clip of known length: the whole stream, keyframes and
  // framing included, within 10 % of the target at a low and a high rate.
  // (Without the length, 16 kbit/s ends 13 % short: the bits saved for the
  // next refresh are never spent.)
  const ClipConfig cc = MovingClip(300);
  const SyntheticClip clip(cc);
  std::vector<cv::Mat> frames;
  for (int t = 0; t < cc.frames; ++t) frames.push_back(clip.Frame(t));
  for (double kbps : {4.0, 16.0}) {
    GroundTruthKnots truth(&clip);
    EncoderConfig ec;
    ec.stream = Stream();
    ec.target_kbps = kbps;
    ec.expected_duration_s = cc.frames / 30.0;
    auto enc = Encoder::Create(ec, &truth);
    ASSERT_TRUE(enc.ok()) << enc.status().message();
    uint64_t bytes = 4 + FramedPacketSize(EncodeStreamHeader(ec.stream).size());
    size_t records = 0, keyframes = 0;
    RecordFraming framing;
    auto add = [&](const Result<std::vector<EncodedFrame>>& batch) {
      ASSERT_TRUE(batch.ok()) << batch.status().message();
      for (const EncodedFrame& e : batch.value())
        bytes += framing.Add(e.packet), ++records, keyframes += e.keyframe != KeyframeReason::kNone;
    };
    for (const cv::Mat& f : frames) add(enc.value()->Encode(ViewOf(f)));
    add(enc.value()->Flush());
    ASSERT_EQ(records, frames.size());
    const double achieved = bytes * 8.0 / ec.expected_duration_s / 1000.0;
    std::printf("target %.0f kbit/s: %.2f kbit/s, %zu keyframes\n", kbps, achieved, keyframes);
    EXPECT_NEAR(achieved / kbps, 1.0, 0.10) << "at " << kbps << " kbit/s";
  }
}

TEST(RoundTripTest, AMovedRateTargetHoldsFromThen) {
  // 16 kbit/s for 4 s, then 6 for 8 s (a sender whose link carries less):
  // the bits spent after the move are about 6 kbit/s's, not 16's; a stream
  // at fixed quality has no target to move, and a rate must be > 0.
  const ClipConfig cc = MovingClip(360);
  const SyntheticClip clip(cc);
  GroundTruthKnots truth(&clip);
  EncoderConfig ec;
  ec.stream = Stream();
  ec.target_kbps = 16;
  auto enc = Encoder::Create(ec, &truth);
  ASSERT_TRUE(enc.ok()) << enc.status().message();
  EXPECT_FALSE(enc.value()->SetTargetKbps(0).ok());
  EXPECT_FALSE(enc.value()->SetTargetKbps(std::numeric_limits<double>::quiet_NaN()).ok());
  RecordFraming framing;
  uint64_t before = 0, after = 0;
  for (int t = 0; t < cc.frames; ++t) {
    if (t == 120) {
      ASSERT_TRUE(enc.value()->SetTargetKbps(6).ok());
    }
    auto batch = enc.value()->Encode(ViewOf(clip.Frame(t)));
    ASSERT_TRUE(batch.ok()) << batch.status().message();
    for (const EncodedFrame& e : batch.value()) (t < 122 ? before : after) += framing.Add(e.packet);
  }
  auto last = enc.value()->Flush();
  ASSERT_TRUE(last.ok());
  for (const EncodedFrame& e : last.value()) after += framing.Add(e.packet);
  const double kbps_before = before * 8.0 / 4.0 / 1000, kbps_after = after * 8.0 / 8.0 / 1000;
  std::printf("16 kbit/s asked: %.2f kbit/s; then 6: %.2f kbit/s\n", kbps_before, kbps_after);
  EXPECT_GT(kbps_before, 10);
  EXPECT_LT(kbps_after, 6 * 1.3);
  EXPECT_GT(kbps_after, 6 * 0.5);

  ec.target_kbps = 0;
  GroundTruthKnots truth2(&clip);
  auto fixed = Encoder::Create(ec, &truth2);
  ASSERT_TRUE(fixed.ok());
  EXPECT_FALSE(fixed.value()->SetTargetKbps(8).ok()) << "fixed quality has no target";
}

TEST(RoundTripTest, LongPacketInterval) {
  // Knots every 16th frame (the longest span), in-betweened by the receiver;
  // 60 frames are not a multiple of 16, so Flush() must end the last span.
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  EncoderConfig ec;
  ec.packet_interval = 16;
  const RunResult r = EncodeAndDecode(Frames(), &truth, ec);
  ASSERT_FALSE(HasFailure());
  EXPECT_EQ(r.frames, size_t(kFrames));
  Report("interval-16", r);
  EXPECT_GT(r.ssim, r.frozen_ssim + 0.1);
  size_t empty = 0;
  for (const auto& p : r.packets) empty += p.empty();
  EXPECT_GE(empty, size_t(kFrames) / 2) << "in-between frames should be empty records";
}

TEST(RoundTripTest, FixedQualityThroughContainerFile) {
  // Fixed keyframe quality, the packets through a real .kc file and back.
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  ASSERT_TRUE(tracker);
  EncoderConfig ec;
  ec.target_kbps = 0;
  ec.keyframe_quality = 90;
  const RunResult r = EncodeAndDecode(Frames(), tracker.get(), ec);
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

// A tracker, an encoder that sends the knots of every frame, and a decoder, all on Stream().
struct EveryFramePipeline {
  std::unique_ptr<Tracker> tracker;
  std::unique_ptr<Encoder> encoder;
  std::unique_ptr<Decoder> decoder;
  explicit EveryFramePipeline(const std::function<void(EncoderConfig*)>& tweak = {}) {
    tracker = PlainTracker();
    if (!tracker) return;
    EncoderConfig ec;
    ec.stream = Stream();
    ec.packet_interval = 1;
    if (tweak) tweak(&ec);
    auto e = Encoder::Create(ec, tracker.get());
    auto d = Decoder::Create(Stream());
    if (e.ok()) encoder = std::move(e.value());
    if (d.ok()) decoder = std::move(d.value());
  }
  bool ok() const { return tracker && encoder && decoder; }
};

// The synthetic clip with something the first frame never showed: a dark
// ellipse that opens in the middle of the picture (a mouth), which no warp of
// the first view can draw.
// The clip `c` with a dark ellipse in the middle, `height(t)` pixels tall at
// frame t (none at 0).
std::vector<cv::Mat> FramesWithMouth(demo::ClipConfig c, int count, const std::function<int(int)>& height) {
  c.frames = count;
  const SyntheticClip clip(c);
  std::vector<cv::Mat> f;
  for (int t = 0; t < count; ++t) {
    cv::Mat m = clip.Frame(t);
    if (height(t) > 0)
      cv::ellipse(m, cv::Point(120, 96), cv::Size(30, height(t)), 0, 0, 360, cv::Scalar(40, 30, 90), -1, cv::LINE_AA);
    f.push_back(m);
  }
  return f;
}

std::vector<cv::Mat> OpeningFrames(int count) {
  return FramesWithMouth({}, count, [](int t) { return int(2 + 22 * std::min(1.0, t / 60.0)); });
}

TEST(RoundTripTest, ViewUpdatesRefreshWithoutKeyframes) {
  // Within one shot a refresh is an AV1 inter picture predicted from what
  // the receiver shows: the decoder follows the encoder byte for byte
  // (EncodeAndDecode checks every frame), no keyframe after the first, each
  // update smaller than a refresh keyframe at the same quality, and the
  // pictures no worse.
  const std::vector<cv::Mat> frames = OpeningFrames(90);
  auto run = [&](bool updates) { return FixedQualityRun(frames, [&](EncoderConfig* c) { c->view_updates = updates; }); };
  const RunResult updated = run(true), keyframed = run(false);
  ASSERT_FALSE(HasFailure());
  Report("refreshed-by-updates", updated);
  Report("refreshed-by-keyframes", keyframed);
  std::printf("updates %zu, keyframes %zu / %zu; bytes %llu / %llu\n", updated.updates, updated.keyframes,
              keyframed.keyframes, (unsigned long long)updated.bytes, (unsigned long long)keyframed.bytes);
  EXPECT_GE(updated.updates, 1u);
  EXPECT_EQ(updated.keyframes, 1u);
  EXPECT_GE(keyframed.keyframes, 2u) << "the clip should need a refresh";
  EXPECT_EQ(keyframed.updates, 0u);
  ASSERT_FALSE(keyframed.refresh_sizes.empty());
  const size_t biggest_update = *std::max_element(updated.update_sizes.begin(), updated.update_sizes.end());
  std::printf("largest update %zu bytes, refresh keyframe %zu bytes\n", biggest_update, keyframed.refresh_sizes[0]);
  EXPECT_LT(biggest_update, keyframed.refresh_sizes[0] * 3 / 4);
  EXPECT_GT(updated.ssim, keyframed.ssim - 0.005);
  EXPECT_GT(updated.psnr, keyframed.psnr - 0.2);
}

TEST(RoundTripTest, AmpleBudgetRefreshesMoreOften) {
  // A mouth that keeps opening and closing, which no warp can draw, so a
  // refresh is always wanted. At 0.19 bits a pixel a second (8 kbit/s at
  // 240x176) view updates stay min_update_interval_s (1 s) apart; at four
  // times the rate the spacing and the pictures shrink to half (never
  // closer), and the picture is better for it than with 1 s between updates
  // at that rate (min_update_interval_s = 2, halved).
  const std::vector<cv::Mat> frames = FramesWithMouth({}, 150, [](int t) {
    return int(std::lround(4 + 20 * (0.5 - 0.5 * std::cos(2 * M_PI * t / 75.0))));
  });
  auto run = [&](double kbps, double min_update_interval_s) {
    EncoderConfig ec;
    ec.target_kbps = kbps;
    ec.expected_duration_s = frames.size() / 30.0;
    ec.min_update_interval_s = min_update_interval_s;
    // The refreshes are under test, and the test must stay quick under the
    // sanitizers: one pass of the knot search, a first keyframe that repays
    // its budget within the first second, a 5-second clip.
    ec.knot_search_passes = 1;
    ec.first_keyframe_seconds = 1.0;
    return TrackAndRoundTrip(frames, ec);
  };
  auto closest = [](const RunResult& r) {
    size_t gap = SIZE_MAX;
    for (size_t i = 1; i < r.update_frames.size(); ++i) gap = std::min(gap, r.update_frames[i] - r.update_frames[i - 1]);
    return gap;
  };
  const RunResult tight = run(8, 1.0), ample = run(32, 1.0), ample_1s = run(32, 2.0);
  ASSERT_FALSE(HasFailure());
  Report("8-kbit/s", tight);
  Report("32-kbit/s", ample);
  Report("32-kbit/s-updates-1s-apart", ample_1s);
  std::printf("updates %zu / %zu / %zu, closest %zu / %zu / %zu frames apart\n", tight.updates, ample.updates,
              ample_1s.updates, closest(tight), closest(ample), closest(ample_1s));
  ASSERT_GE(tight.updates, 2u);
  ASSERT_GE(ample.updates, 2u);
  ASSERT_GE(ample_1s.updates, 2u);
  EXPECT_GE(closest(tight), 30u) << "1 s at 30 fps";
  EXPECT_GE(closest(ample_1s), 30u);
  EXPECT_LT(closest(ample), 30u);
  EXPECT_GE(closest(ample), 15u) << "never closer than half the interval";
  EXPECT_GT(ample.updates, ample_1s.updates);
  EXPECT_GT(ample.ssim, ample_1s.ssim);
}

// The synthetic clip, moving gently (a head held fairly still), with a dark
// ellipse (a mouth) that opens at once and closes again every second: two
// appearances that alternate.
TEST(RoundTripTest, UpdatesOfAStillSceneSharpenAPictureCodedSmall) {
  // A still, finely textured scene with a mouth that opens and closes, on a
  // budget that codes the first view at half size. The updates predict from
  // what the receiver shows, so the still part costs them little: they go
  // to a finer scale than the keyframe's, and the still part sharpens
  // instead of staying as blurred as the first view for the whole shot.
  demo::ClipConfig c;
  c.shift_x = c.shift_y = c.rotation_deg = c.bump_amplitude = 0;
  c.contrast = 60;
  c.noise_sigma = 1.0;
  const std::vector<cv::Mat> frames = FramesWithMouth(c, 240, [](int t) {
    return int(std::lround(4 + 20 * (0.5 - 0.5 * std::cos(2 * M_PI * t / 60.0))));
  });
  EncoderConfig ec;
  ec.target_kbps = 6;
  ec.expected_duration_s = frames.size() / 30.0;
  ec.knot_search_passes = 1;  // quick under the sanitizers; the pictures are under test
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  ASSERT_TRUE(tracker);
  std::vector<cv::Mat> decoded;
  const RunResult r = EncodeAndDecode(frames, tracker.get(), ec, WarpKind::kMesh, &decoded);
  ASSERT_FALSE(HasFailure());
  ASSERT_EQ(decoded.size(), frames.size());
  Report("still-scene-6-kbit/s", r);
  uint32_t keyframe_scale = 0;
  std::vector<uint32_t> update_scales;
  for (const std::vector<uint8_t>& packet : r.packets) {
    wire::Packet p;
    ASSERT_TRUE(p.ParseFromArray(packet.data(), int(packet.size())));
    if (p.body_case() == wire::Packet::kKeyframe) keyframe_scale = std::max(1u, p.keyframe().image_scale());
    if (p.body_case() == wire::Packet::kViewUpdate) update_scales.push_back(std::max(1u, p.view_update().image_scale()));
  }
  // The still top left, away from the mouth: its SSIM over the first and the last second.
  const cv::Rect still(0, 0, 96, 64);
  auto still_ssim = [&](size_t from, size_t to) {
    double sum = 0;
    for (size_t t = from; t < to; ++t) sum += demo::Ssim(decoded[t](still), frames[t](still));
    return sum / double(to - from);
  };
  const double first = still_ssim(0, 30), last = still_ssim(frames.size() - 30, frames.size());
  std::printf("keyframe scale %u, %zu updates, scales", keyframe_scale, update_scales.size());
  for (uint32_t s : update_scales) std::printf(" %u", s);
  std::printf("; still part SSIM %.4f over the first second, %.4f over the last\n", first, last);
  EXPECT_EQ(r.keyframes, 1u);
  ASSERT_GE(keyframe_scale, 2u) << "the budget should code the first view small";
  ASSERT_GE(update_scales.size(), 2u);
  EXPECT_LT(*std::min_element(update_scales.begin(), update_scales.end()), keyframe_scale);
  EXPECT_GT(last, first + 0.11);  // 0.129 here; 0.089 with every update at the keyframe's scale
}

std::vector<cv::Mat> BlinkingFrames(int count) {
  demo::ClipConfig c;
  c.shift_x = 2.0, c.shift_y = 1.0, c.rotation_deg = 0.5, c.bump_amplitude = 1.5;
  return FramesWithMouth(c, count, [](int t) { return (t / 30) % 2 == 1 ? 22 : 0; });
}

TEST(RoundTripTest, ViewMemoryShowsARecurringAppearanceAgain) {
  // The mouth opens, closes, opens and closes. With a memory of views the
  // first opening is sent as a view update and the rest are switches to the
  // stored views, a few bits each; with a memory of one view every change
  // is another update. The decoder follows the encoder byte for byte
  // through the switches' cross-dissolves (EncodeAndDecode).
  const std::vector<cv::Mat> frames = BlinkingFrames(150);
  auto run = [&](uint32_t memory) {
    return FixedQualityRun(frames, [&](EncoderConfig* c) { c->stream.view_memory = memory; });
  };
  const RunResult remembered = run(16), forgotten = run(1);
  ASSERT_FALSE(HasFailure());
  Report("view-memory-16", remembered);
  Report("view-memory-1", forgotten);
  uint64_t remembered_bytes = 0, forgotten_bytes = 0;
  for (size_t b : remembered.update_sizes) remembered_bytes += b;
  for (size_t b : forgotten.update_sizes) forgotten_bytes += b;
  std::printf("memory 16: %zu updates (%llu B), %zu switches; memory 1: %zu updates (%llu B), %zu switches\n",
              remembered.updates, (unsigned long long)remembered_bytes, remembered.switches, forgotten.updates,
              (unsigned long long)forgotten_bytes, forgotten.switches);
  EXPECT_EQ(remembered.keyframes, 1u);
  EXPECT_GE(forgotten.updates, 3u) << "each change should need a refresh without a memory";
  EXPECT_EQ(forgotten.switches, 0u);
  EXPECT_GE(remembered.switches, 2u);
  EXPECT_LE(remembered.updates, forgotten.updates - 2);
  EXPECT_LT(remembered.bytes, forgotten.bytes * 3 / 4);
  EXPECT_GT(remembered.ssim, forgotten.ssim - 0.01);
}

TEST(RoundTripTest, OnlyViewsTheReceiverReportsAreReused) {
  // A streaming receiver reports the views it holds (Decoder::StoredViews,
  // Encoder::AcknowledgeViews): reporting what the decoder holds lets the
  // encoder switch as before; reporting an empty memory stops every switch
  // and every second reference, and the decoder still follows byte for byte.
  const std::vector<cv::Mat> frames = BlinkingFrames(150);
  auto run = [&](bool report_truth) {
    const std::unique_ptr<Tracker> tracker = PlainTracker();
    EncoderConfig ec = FixedQualityConfig();
    ec.stream = Stream();
    auto enc = Encoder::Create(ec, tracker.get());
    auto dec = Decoder::Create(ec.stream);
    EXPECT_TRUE(enc.ok() && dec.ok());
    size_t switches = 0;
    if (!enc.ok() || !dec.ok()) return switches;
    for (size_t t = 0; t <= frames.size(); ++t) {
      auto batch = t < frames.size() ? enc.value()->Encode(ViewOf(frames[t])) : enc.value()->Flush();
      EXPECT_TRUE(batch.ok());
      if (!batch.ok()) return switches;
      for (const EncodedFrame& e : batch.value()) {
        EXPECT_TRUE(dec.value()->Decode(e.packet.data(), e.packet.size()).ok());
        switches += e.view_switch;
      }
      if (!batch->empty()) {
        EXPECT_EQ(dec.value()->picture().pixels, enc.value()->reconstruction().pixels) << "frame " << t;
      }
      const std::vector<uint32_t> held = dec.value()->StoredViews();
      enc.value()->AcknowledgeViews(report_truth ? held : std::vector<uint32_t>(held.size(), 0));
    }
    return switches;
  };
  const size_t with_reports = run(true), with_nothing_held = run(false);
  ASSERT_FALSE(HasFailure());
  std::printf("switches: %zu with true reports, %zu when nothing is reported held\n", with_reports, with_nothing_held);
  EXPECT_GE(with_reports, 2u);
  EXPECT_EQ(with_nothing_held, 0u);
}

TEST(RoundTripTest, ViewMemoryReturnsToASceneSeenBefore) {
  // Two scenes, A then B then A again (a conversation cut between two
  // people): the return to A is a knot refresh naming A's stored view, its
  // knots relocated by the tracker, instead of a third keyframe. The decoder
  // follows byte for byte; the pictures after the return are as good as a
  // new keyframe's.
  demo::ClipConfig ca, cb;
  ca.frames = cb.frames = 120;
  ca.shift_x = cb.shift_x = 2.0, ca.shift_y = cb.shift_y = 1.0, ca.rotation_deg = cb.rotation_deg = 0.5;
  cb.seed = 7;
  const SyntheticClip a(ca), b(cb);
  std::vector<cv::Mat> frames;
  for (int t = 0; t < 120; ++t) frames.push_back(t < 40 || t >= 80 ? a.Frame(t) : b.Frame(t));
  auto run = [&](uint32_t memory) {
    return FixedQualityRun(frames, [&](EncoderConfig* c) { c->stream.view_memory = memory; });
  };
  const RunResult remembered = run(16), forgotten = run(1);
  ASSERT_FALSE(HasFailure());
  Report("return-with-memory", remembered);
  Report("return-without-memory", forgotten);
  EXPECT_EQ(forgotten.keyframes, 3u);
  EXPECT_EQ(remembered.keyframes, 2u) << "the return to A should reuse its view";
  EXPECT_GE(remembered.switches, 1u);
  EXPECT_LT(remembered.bytes, forgotten.bytes * 5 / 6);
  EXPECT_GT(remembered.ssim, forgotten.ssim - 0.02);
}

TEST(RoundTripTest, ToneFollowsExposureDrift) {
  // The synthetic clip darkening to 70 % and turning warmer over three
  // seconds, as a webcam's exposure and white balance do: knot packets that
  // carry a gain and offset per channel keep the picture's colours, which
  // the knots alone cannot; fixed quality, no view updates, so only the tone
  // differs. The decoder follows the encoder byte for byte.
  demo::ClipConfig c;
  c.frames = 90;
  const SyntheticClip clip(c);
  std::vector<cv::Mat> frames;
  for (int t = 0; t < c.frames; ++t) {
    const double k = 1.0 - 0.3 * t / (c.frames - 1.0);
    cv::Mat g;
    cv::multiply(clip.Frame(t), cv::Scalar(k * 0.95, k, k * 1.05), g);
    frames.push_back(g);
  }
  auto run = [&](bool tone) {
    EncoderConfig ec = FixedQualityConfig();
    ec.view_updates = false;
    ec.refresh_error = 1e9;  // one view: what the tone does, not refreshes
    ec.tone_compensation = tone;
    return TrackAndRoundTrip(frames, ec);
  };
  const RunResult toned = run(true), plain = run(false);
  ASSERT_FALSE(HasFailure());
  Report("with-tone", toned);
  Report("without-tone", plain);
  EXPECT_EQ(toned.keyframes, 1u);
  EXPECT_EQ(plain.keyframes, 1u);
  EXPECT_GT(toned.psnr, plain.psnr + 3.0);
  EXPECT_GT(toned.ssim, plain.ssim);
  EXPECT_LT(toned.param_bytes, plain.param_bytes + 200) << "a tone costs a few bytes a change";
}

TEST(RoundTripTest, KnotRefreshRestoresALostTone) {
  // A decoder that lost the packets setting the tone shows the wrong
  // colours until the next knot refresh, which carries the whole tone. The
  // exposure falls by a quarter over frames 20-30 (slowly enough for the
  // tracker), then stays.
  std::vector<cv::Mat> frames;
  for (int t = 0; t < kFrames; ++t) {
    cv::Mat g;
    cv::multiply(Frames()[t], cv::Scalar::all(1.0 - 0.25 * std::clamp((t - 20) / 10.0, 0.0, 1.0)), g);
    frames.push_back(g);
  }
  EveryFramePipeline p([](EncoderConfig* c) {
    c->target_kbps = 0;
    c->knot_refresh_s = 1.0;
    c->refresh_error = 1e9;
  });
  ASSERT_TRUE(p.ok());
  Encoder* enc = p.encoder.get();
  Decoder* dec = p.decoder.get();
  int lost_at = -1, exact_at = -1;
  for (int t = 0; t < kFrames; ++t) {
    const EncodedFrame e = Single(enc->Encode(ViewOf(frames[t])));
    ASSERT_FALSE(HasFailure());
    wire::Packet p;
    const bool parsed = !e.packet.empty() && p.ParseFromArray(e.packet.data(), int(e.packet.size()));
    bool sets_tone = false;
    if (parsed && p.body_case() == wire::Packet::kParams) {
      auto m = DecodeMotion(reinterpret_cast<const uint8_t*>(p.params().data()), p.params().size(),
                            e.knots - 12);  // border knots of a 240x176 stream: 4 per edge
      sets_tone = m.ok() && m->tone;
    }
    if (exact_at < 0 && sets_tone) {  // every tone before the first refresh after the ramp is lost
      if (lost_at < 0) lost_at = t;
      dec->DecodeLost();
      continue;
    }
    const Status st = dec->Decode(e.packet.data(), e.packet.size());
    if (!st.ok()) {
      // After the loss, a knot packet that predicts from the lost history is
      // refused, and a receiver shows the picture it has (as net/'s does)
      // until the refresh.
      ASSERT_TRUE(lost_at >= 0 && exact_at < 0 && parsed && p.body_case() == wire::Packet::kParams)
          << "frame " << t << ": " << st.message();
      continue;
    }
    const bool same = dec->picture().pixels == enc->reconstruction().pixels;
    if (lost_at >= 0 && exact_at < 0 && t > 31 && parsed && p.body_case() == wire::Packet::kKnotRefresh) {
      EXPECT_TRUE(same) << "frame " << t << ": the refresh must restore knots and tone";
      exact_at = t;
    }
  }
  ASSERT_GE(lost_at, 0) << "no packet set a tone";
  EXPECT_GT(exact_at, lost_at) << "no refresh after the loss";
  std::printf("tone lost at frame %d, exact again at the refresh of frame %d\n", lost_at, exact_at);
}

TEST(RoundTripTest, LostViewUpdateIsRepairedByTheRequestedKeyframe) {
  // A decoder that loses a view update shows the old view; a knot refresh
  // could not put that right, so the request after it brings a keyframe.
  const std::vector<cv::Mat> frames = OpeningFrames(90);
  EveryFramePipeline p([](EncoderConfig* c) {
    c->target_kbps = 0;
    c->keyframe_quality = 60;
  });
  ASSERT_TRUE(p.ok());
  Encoder* enc = p.encoder.get();
  Decoder* dec = p.decoder.get();
  int lost_at = -1, requested_at = -1, keyframe_at = -1;
  for (int t = 0; t < int(frames.size()); ++t) {
    if (lost_at >= 0 && requested_at < 0 && t == lost_at + 3) {
      EXPECT_FALSE(dec->knots_in_sync());
      enc->RequestKnotRefresh();
      requested_at = t;
    }
    const EncodedFrame e = Single(enc->Encode(ViewOf(frames[t])));
    ASSERT_FALSE(HasFailure());
    if (e.view_update && lost_at < 0) {
      lost_at = t;
      dec->DecodeLost();
    } else {
      const Status st = dec->Decode(e.packet.data(), e.packet.size());
      if (e.keyframe != KeyframeReason::kNone) {
        EXPECT_TRUE(st.ok()) << "frame " << t << ": " << st.message();
      }
    }
    if (requested_at >= 0 && keyframe_at < 0 && t >= requested_at) {
      EXPECT_EQ(e.keyframe, KeyframeReason::kRequested) << "frame " << t;
      keyframe_at = t;
    }
    if (lost_at >= 0 && t > lost_at && keyframe_at < 0) {
      EXPECT_NE(dec->picture().pixels, enc->reconstruction().pixels) << "frame " << t;
    }
    if (keyframe_at >= 0) {
      EXPECT_EQ(dec->picture().pixels, enc->reconstruction().pixels) << "frame " << t;
    }
  }
  ASSERT_GE(lost_at, 0) << "no view update in the clip";
  EXPECT_EQ(keyframe_at, requested_at);
}

TEST(RoundTripTest, SceneCutKeyframeAndLossRecovery) {
  // Clip A then clip B: a cut at frame 30 that must become a keyframe. A
  // decoder that loses a parameter packet conceals and drifts from the
  // encoder, then is back in step from the keyframe on.
  const SyntheticClip a;
  demo::ClipConfig cb;
  cb.seed = 99;
  const SyntheticClip b(cb);
  std::vector<cv::Mat> frames;
  for (int t = 0; t < 30; ++t) frames.push_back(a.Frame(t));
  for (int t = 0; t < 20; ++t) frames.push_back(b.Frame(t));
  EveryFramePipeline p;
  ASSERT_TRUE(p.ok());
  Encoder* enc = p.encoder.get();
  Decoder* dec = p.decoder.get();
  bool differed = false;
  for (size_t t = 0; t < frames.size(); ++t) {
    const EncodedFrame e = Single(enc->Encode(ViewOf(frames[t])));
    ASSERT_FALSE(HasFailure());
    if (t == 30) {
      EXPECT_NE(e.keyframe, KeyframeReason::kNone) << "the cut is not a keyframe";
    } else if (t > 0 && t < 30) {
      EXPECT_EQ(e.keyframe, KeyframeReason::kNone) << "frame " << t;
    }
    if (t == 12) {
      ASSERT_FALSE(e.packet.empty()) << "the lost frame should carry motion";
      const Image before = dec->picture();
      dec->DecodeLost();
      EXPECT_EQ(dec->picture().pixels, before.pixels) << "a lost frame holds the picture";
      continue;
    }
    ASSERT_TRUE(dec->Decode(e.packet.data(), e.packet.size()).ok()) << "frame " << t;
    const bool same = dec->picture().pixels == enc->reconstruction().pixels;
    if (t > 12 && t < 30) differed |= !same;
    if (t >= 30) {
      ASSERT_TRUE(same) << "frame " << t << ": not back in step after the keyframe";
    }
  }
  EXPECT_TRUE(differed) << "losing a moving frame's packet should show until the next keyframe";
}

// An encoder on the synthetic clip's ground-truth knots and a decoder for
// its stream, with packet_interval `interval` and whatever `tweak` sets.
struct TruthPair {
  SyntheticClip clip;
  GroundTruthKnots truth{&clip};
  EncoderConfig config;
  std::unique_ptr<Encoder> enc;
  std::unique_ptr<Decoder> dec;
  explicit TruthPair(int interval, const std::function<void(EncoderConfig*)>& tweak = {}) {
    config.stream = Stream();
    config.packet_interval = interval;
    if (tweak) tweak(&config);
    auto e = Encoder::Create(config, &truth);
    auto d = Decoder::Create(config.stream);
    EXPECT_TRUE(e.ok() && d.ok());
    if (e.ok()) enc = std::move(e).value();
    if (d.ok()) dec = std::move(d).value();
  }
  bool ok() const { return enc && dec; }
};

// Loses the knot packet of frame 20 and returns how far the decoder is off
// afterwards at worst, and what one frame of motion changes.
void LoseOnePacket(bool history, double* one_frame, double* worst_after, bool* in_sync_after) {
  TruthPair pair(1, [&](EncoderConfig* c) { c->predict_from_history = history; });
  ASSERT_TRUE(pair.ok());
  auto& enc = pair.enc;
  auto& dec = pair.dec;
  Image previous;
  int errors = 0;
  *worst_after = 0;
  for (int t = 0; t < kFrames; ++t) {
    const EncodedFrame e = Single(enc->Encode(ViewOf(Frames()[t])));
    ASSERT_FALSE(::testing::Test::HasFailure());
    ASSERT_TRUE(t == 0 || e.keyframe == KeyframeReason::kNone) << "the test needs one view throughout";
    const Image& rec = enc->reconstruction();
    if (t == 20) {
      *one_frame = MeanAbsDiff(rec, previous);
      dec->DecodeLost();
    } else {
      errors += !dec->Decode(e.packet.data(), e.packet.size()).ok();
    }
    if (t > 20) *worst_after = std::max(*worst_after, MeanAbsDiff(dec->picture(), rec));
    previous = rec;
  }
  *in_sync_after = dec->knots_in_sync();
  EXPECT_EQ(errors, 0) << "the packets after a loss must still decode";
}

TEST(RoundTripTest, LossCostsOneFrameOfMotionWithoutHistoryPrediction) {
  // Without prediction from the history, after one lost parameter packet
  // the decoder is a frame's motion behind the encoder: the knots are sent
  // relative to where they were, so it stays about that far off until the
  // next keyframe, but the packets that follow must still decode to the same
  // motion (no desynchronised coder). With the history, the loss also
  // changes what later packets predict from: further off, until a refresh.
  double one_frame = 0, plain = 0, predicted = 0;
  bool plain_sync = true, predicted_sync = true;
  LoseOnePacket(false, &one_frame, &plain, &plain_sync);
  LoseOnePacket(true, &one_frame, &predicted, &predicted_sync);
  ASSERT_FALSE(HasFailure());
  std::printf("loss at frame 20: one frame of motion changes the picture by %.2f; afterwards the decoder is up to "
              "%.2f off without prediction from the history, %.2f with it\n", one_frame, plain, predicted);
  EXPECT_LT(plain, 2 * one_frame + 1.0);
  EXPECT_FALSE(plain_sync);
  EXPECT_FALSE(predicted_sync) << "the decoder knows it may be off";
}

// The kind of a record: 'k' keyframe, 'p' knot packet, 'r' knot refresh, '-' empty.
char RecordKind(const std::vector<uint8_t>& record) {
  if (record.empty()) return '-';
  wire::Packet p;
  if (!p.ParseFromArray(record.data(), int(record.size()))) return '?';
  return p.has_keyframe() ? 'k' : p.has_knot_refresh() ? 'r' : p.has_params() ? 'p' : '?';
}

TEST(RoundTripTest, KnotRefreshPutsTheDecoderRightAfterLoss) {
  // With a knot refresh every second, a lost knot packet leaves the decoder
  // off (and saying so) only until the next refresh; from there it shows
  // exactly the encoder's picture again.
  TruthPair pair(1, [](EncoderConfig* c) { c->knot_refresh_s = 1.0; });
  ASSERT_TRUE(pair.ok());
  auto& enc = pair.enc;
  auto& dec = pair.dec;
  std::string kinds;
  int lost_at = -1, resynced_at = -1, refused = 0;
  double worst_while_off = 0;
  for (int t = 0; t < kFrames; ++t) {
    const EncodedFrame e = Single(enc->Encode(ViewOf(Frames()[t])));
    ASSERT_FALSE(HasFailure());
    kinds += RecordKind(e.packet);
    if (lost_at < 0 && t >= 35 && kinds.back() == 'p') {
      lost_at = t;
      dec->DecodeLost();
      EXPECT_FALSE(dec->knots_in_sync());
    } else {
      const Status st = dec->Decode(e.packet.data(), e.packet.size());
      // Until the refresh, a packet that predicts from the history the loss
      // took may be refused; the decoder then holds what it shows.
      const bool may_refuse = lost_at >= 0 && resynced_at < 0 && kinds.back() == 'p';
      if (!st.ok()) ++refused;
      ASSERT_TRUE(st.ok() || (may_refuse && st.message().find("history") != std::string::npos))
          << "frame " << t << ": " << st.message();
    }
    const bool same = dec->picture().pixels == enc->reconstruction().pixels;
    if (lost_at >= 0 && resynced_at < 0) {
      if (kinds.back() == 'r') {
        resynced_at = t;
        EXPECT_TRUE(dec->knots_in_sync());
        EXPECT_TRUE(same) << "frame " << t << ": the refresh must make the decoder exact";
      } else {
        EXPECT_FALSE(dec->knots_in_sync()) << "frame " << t;
        worst_while_off = std::max(worst_while_off, MeanAbsDiff(dec->picture(), enc->reconstruction()));
      }
    } else {
      EXPECT_TRUE(same) << "frame " << t;
      EXPECT_TRUE(dec->knots_in_sync()) << "frame " << t;
    }
  }
  std::printf("records: %s\nlost at frame %d, exact again at frame %d (up to %.2f grey levels off before, %d packets "
              "refused)\n",
              kinds.c_str(), lost_at, resynced_at, worst_while_off, refused);
  ASSERT_GE(lost_at, 0);
  ASSERT_GE(resynced_at, 0) << "no refresh after the loss";
  EXPECT_LE(resynced_at - lost_at, 31) << "refreshes at least once a second (30 fps)";
  EXPECT_GT(worst_while_off, 0.0) << "the loss should have mattered";
  EXPECT_EQ(std::count(kinds.begin(), kinds.end(), 'k'), 1);
  EXPECT_GE(std::count(kinds.begin(), kinds.end(), 'r'), 2) << "a refresh every second of the clip";
}

TEST(RoundTripTest, RequestedKnotRefreshComesNext) {
  TruthPair pair(2);  // knot_refresh_s 0: only on request
  ASSERT_TRUE(pair.ok());
  auto& enc = pair.enc;
  auto& dec = pair.dec;
  std::string kinds;
  for (int t = 0; t < 40; ++t) {
    if (t == 21) enc->RequestKnotRefresh();
    auto batch = enc->Encode(ViewOf(Frames()[t]));
    ASSERT_TRUE(batch.ok());
    for (const EncodedFrame& e : batch.value()) {
      kinds += RecordKind(e.packet);
      ASSERT_TRUE(dec->Decode(e.packet.data(), e.packet.size()).ok());
    }
    if (!batch->empty()) {
      EXPECT_EQ(dec->picture().pixels, enc->reconstruction().pixels) << "frame " << t;
    }
  }
  std::printf("records: %s\n", kinds.c_str());
  EXPECT_EQ(std::count(kinds.begin(), kinds.end(), 'r'), 1) << kinds;
  const size_t first_after = kinds.find_first_of("pr", 21);
  ASSERT_NE(first_after, std::string::npos);
  EXPECT_EQ(kinds[first_after], 'r') << kinds;
}

TEST(RoundTripTest, LostInBetweenRecordKeepsKnotsInSync) {
  TruthPair pair(3);
  ASSERT_TRUE(pair.ok());
  auto& enc = pair.enc;
  auto& dec = pair.dec;
  bool dropped = false;
  for (int t = 0; t < 30; ++t) {
    auto batch = enc->Encode(ViewOf(Frames()[t]));
    ASSERT_TRUE(batch.ok());
    for (size_t j = 0; j < batch->size(); ++j) {
      const EncodedFrame& e = batch.value()[j];
      if (!dropped && t > 10 && j == 1 && e.packet.empty()) {
        dec->DecodeLost();  // the middle of a span: nothing is lost
        dropped = true;
      } else {
        ASSERT_TRUE(dec->Decode(e.packet.data(), e.packet.size()).ok());
      }
      EXPECT_TRUE(dec->knots_in_sync()) << "frame " << t;
    }
  }
  EXPECT_TRUE(dropped);
}

// Mean distance (pixels) between the knots a receiver shows on the frames
// between knot packets and where the clip's points truly are, with knots
// sent every 6th frame and in-betweened `how`.
double InbetweenError(InbetweenKind how, double* sent_error) {
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  EncoderConfig ec;
  ec.stream = Stream();
  ec.stream.inbetween = how;
  ec.packet_interval = 6;
  ec.quant_step = 1;
  ec.target_kbps = 0;  // no rate control: the same knots either way
  auto enc = Encoder::Create(ec, &truth);
  EXPECT_TRUE(enc.ok());
  if (!enc.ok()) return 0;
  ReceiverState rs(ec.stream, DecoderConfig{});
  GroundTruthKnots oracle(&clip);  // where the points truly are, frame by frame
  std::vector<int> match;  // receiver knot -> ground-truth knot
  double between = 0, at_packets = 0;
  int n_between = 0, n_packets = 0, t = 0;
  auto take = [&](const std::vector<EncodedFrame>& batch) {
    for (const EncodedFrame& e : batch) {
      EXPECT_TRUE(rs.Apply(e.packet.data(), e.packet.size()).ok());
      ExpectPixelKnotsAreEighths(rs, t);
      const std::vector<Knot> now(rs.knots_px().begin() + rs.border_count(), rs.knots_px().end());
      auto tr = t == 0 ? oracle.Reseed(ViewOf(Frames()[t])) : oracle.Track(ViewOf(Frames()[t]));
      if (match.empty()) {
        for (const Knot& r : now) {
          size_t best = 0;
          for (size_t j = 1; j < tr->knots.size(); ++j)
            if (std::hypot(tr->knots[j].x - r.x, tr->knots[j].y - r.y) <
                std::hypot(tr->knots[best].x - r.x, tr->knots[best].y - r.y))
              best = j;
          match.push_back(int(best));
        }
      }
      double err = 0;
      for (size_t i = 0; i < now.size(); ++i)
        err += std::hypot(now[i].x - tr->knots[match[i]].x, now[i].y - tr->knots[match[i]].y);
      err /= double(now.size());
      if (t % 6 == 0) {
        at_packets += err, ++n_packets;
      } else if (t > 12) {  // the spline needs two packets before
        between += err, ++n_between;
      }
      ++t;
    }
  };
  for (int f = 0; f < kFrames; ++f) {
    auto batch = enc.value()->Encode(ViewOf(Frames()[f]));
    EXPECT_TRUE(batch.ok());
    if (batch.ok()) take(batch.value());
  }
  auto rest = enc.value()->Flush();
  if (rest.ok()) take(rest.value());
  *sent_error = at_packets / std::max(1, n_packets);
  return between / std::max(1, n_between);
}

TEST(RoundTripTest, RbfInTimeFollowsCurvedMotionBetweenPackets) {
  double sent_linear = 0, sent_rbf = 0;
  const double linear = InbetweenError(InbetweenKind::kLinear, &sent_linear);
  const double rbf = InbetweenError(InbetweenKind::kRbfTime, &sent_rbf);
  ASSERT_FALSE(HasFailure());
  std::printf("knots every 6th frame: error between packets linear %.3f px, RBF in time %.3f px "
              "(at the packets %.3f / %.3f px)\n", linear, rbf, sent_linear, sent_rbf);
  EXPECT_LT(rbf, linear);
  EXPECT_NEAR(sent_linear, sent_rbf, 0.02) << "at the packets both are the sent knots";
}

TEST(RoundTripTest, CorruptPacketsAreConcealed) {
  // Garbage in place of a packet is an error, concealed like a loss; the
  // decoder keeps working and never shows a picture of the wrong size.
  EveryFramePipeline p;
  ASSERT_TRUE(p.ok());
  Encoder* enc = p.encoder.get();
  Decoder* dec = p.decoder.get();
  // Before any keyframe a parameter packet is refused.
  const EncodedFrame e0 = Single(enc->Encode(ViewOf(Frames()[0])));
  const EncodedFrame e1 = Single(enc->Encode(ViewOf(Frames()[1])));
  ASSERT_FALSE(HasFailure());
  ASSERT_EQ(e0.keyframe, KeyframeReason::kFirst);
  if (!e1.packet.empty()) {
    EXPECT_FALSE(dec->Decode(e1.packet.data(), e1.packet.size()).ok());
  }
  EXPECT_FALSE(dec->has_view());
  ASSERT_TRUE(dec->Decode(e0.packet.data(), e0.packet.size()).ok());
  std::mt19937 rng(1);
  for (int i = 0; i < 500; ++i) {
    std::vector<uint8_t> junk(1 + rng() % 40);
    for (uint8_t& v : junk) v = static_cast<uint8_t>(rng());
    if (i % 3 == 0) junk[0] = 0x12;  // field 2 (params), length-delimited
    if (i % 3 == 0 && junk.size() > 1) junk[1] = static_cast<uint8_t>(junk.size() - 2);
    (void)dec->Decode(junk.data(), junk.size());
    ASSERT_EQ(dec->picture().width, 240);
    ASSERT_EQ(dec->picture().pixels.size(), 240u * 176 * 3);
  }
}

// A knot source that reports a scripted set per frame: knots in unusual
// places and counts the tracker would not produce, to check the encoder and
// decoder stay in step whatever the source says.
class ScriptedKnots : public KnotSource {
 public:
  explicit ScriptedKnots(std::function<KnotSet(int frame)> script) : script_(std::move(script)) {}
  Result<KnotSet> Track(const FrameView&) override { return script_(++frame_); }
  Result<KnotSet> Reseed(const FrameView&) override { return script_(frame_); }

 private:
  std::function<KnotSet(int)> script_;
  int frame_ = 0;
};

KnotSet Set(std::vector<Knot> knots, uint32_t generation = 1) {
  KnotSet s;
  s.repaired.assign(knots.size(), 0);
  s.knots = std::move(knots);
  s.generation = generation;
  return s;
}

// Encodes 24 frames with `source` at packet interval 1 and checks the
// decoder after every frame; returns the keyframe reasons.
std::vector<KeyframeReason> RunScripted(KnotSource* source) {
  EncoderConfig ec;
  ec.stream = Stream();
  ec.packet_interval = 1;
  auto enc = Encoder::Create(ec, source);
  EXPECT_TRUE(enc.ok());
  auto dec = Decoder::Create(Stream());
  std::vector<KeyframeReason> reasons;
  if (!enc.ok() || !dec.ok()) return reasons;
  for (int t = 0; t < 24; ++t) {
    auto batch = enc.value()->Encode(ViewOf(Frames()[t]));
    EXPECT_TRUE(batch.ok()) << "frame " << t << ": " << batch.status().message();
    if (!batch.ok()) return reasons;
    for (const EncodedFrame& e : batch.value()) {
      reasons.push_back(e.keyframe);
      const Status st = dec.value()->Decode(e.packet.data(), e.packet.size());
      EXPECT_TRUE(st.ok()) << "frame " << t << ": " << st.message();
    }
    EXPECT_EQ(dec.value()->picture().pixels, enc.value()->reconstruction().pixels) << "frame " << t;
    if (::testing::Test::HasFailure()) return reasons;
  }
  return reasons;
}

TEST(RoundTripTest, UnusualKnotSetsStayInStep) {
  {
    SCOPED_TRACE("no tracked knots: border knots only");
    ScriptedKnots none([](int) { return Set({}); });
    const auto reasons = RunScripted(&none);
    EXPECT_EQ(reasons.size(), 24u);
  }
  {
    SCOPED_TRACE("knots on the frame edge, at the corners, duplicated, outside the frame and not finite");
    ScriptedKnots odd([](int t) {
      const float d = 0.37f * t;
      return Set({{0, 0}, {239, 175}, {120 + d, 0}, {0, 88 - d}, {50 + d, 60}, {50 + d, 60}, {-30 - d, 40},
                  {260 + d, 190 + d}, {std::nanf(""), 10}, {100, std::numeric_limits<float>::infinity()},
                  {1e30f, -1e30f}, {90 - d, 120 + d}});
    });
    const auto reasons = RunScripted(&odd);
    EXPECT_EQ(reasons.size(), 24u);
  }
  {
    SCOPED_TRACE("the most knots a view may have");
    ScriptedKnots many([](int t) {
      std::vector<Knot> k;
      for (int i = 0; i < kMaxKnots; ++i)
        k.push_back(Knot{float(5 + (i * 37) % 230) + 0.1f * t, float(5 + (i * 53) % 166) - 0.05f * t});
      return Set(k);
    });
    const auto reasons = RunScripted(&many);
    EXPECT_EQ(reasons.size(), 24u);
  }
  {
    SCOPED_TRACE("the count changes with the same generation: a new view is needed");
    ScriptedKnots changing([](int t) {
      std::vector<Knot> k = {{40, 40}, {200, 40}, {120, 90}, {40, 140}, {200, 140}};
      if (t >= 10) k.push_back({120, 30});
      return Set(k);
    });
    const auto reasons = RunScripted(&changing);
    ASSERT_EQ(reasons.size(), 24u);
    EXPECT_NE(reasons[10], KeyframeReason::kNone) << "a changed knot count must start a new view";
  }
}

TEST(RoundTripTest, TooManyKnotsIsAnError) {
  ScriptedKnots too_many([](int) { return Set(std::vector<Knot>(kMaxKnots + 1, Knot{10, 10})); });
  EncoderConfig ec;
  ec.stream = Stream();
  auto enc = Encoder::Create(ec, &too_many);
  ASSERT_TRUE(enc.ok());
  EXPECT_EQ(enc.value()->Encode(ViewOf(Frames()[0])).status().code(), StatusCode::kInvalidArgument);
}

TEST(RoundTripTest, PaddedFrameViewsEncodeTheSame) {
  // Frames whose rows are further apart than 3 * width (a crop of a larger
  // buffer) must give the very same records.
  auto records = [](bool padded) {
    const SyntheticClip clip;
    GroundTruthKnots truth(&clip);
    EncoderConfig ec;
    ec.stream = Stream();
    auto enc = Encoder::Create(ec, &truth);
    EXPECT_TRUE(enc.ok());
    std::vector<std::vector<uint8_t>> out;
    for (int t = 0; t <= 20; ++t) {
      Result<std::vector<EncodedFrame>> batch = std::vector<EncodedFrame>();
      cv::Mat big;
      if (t < 20) {
        const cv::Mat& f = Frames()[t];
        big = cv::Mat(f.rows + 8, f.cols + 21, CV_8UC3, cv::Scalar(255, 0, 255));
        f.copyTo(big(cv::Rect(13, 5, f.cols, f.rows)));
        batch = enc.value()->Encode(ViewOf(padded ? big(cv::Rect(13, 5, f.cols, f.rows)) : f));
      } else {
        batch = enc.value()->Flush();
      }
      EXPECT_TRUE(batch.ok());
      if (!batch.ok()) break;
      for (const EncodedFrame& e : batch.value()) out.push_back(e.packet);
    }
    return out;
  };
  const auto tight = records(false), padded = records(true);
  ASSERT_EQ(tight.size(), 20u);
  EXPECT_TRUE(tight == padded) << "the encoder reads outside the frame or ignores the stride";
}

// Encodes the clip at packet interval 4 with ground-truth knots and feeds the
// decoder through `deliver(record index, record, decoder)`; returns, per
// batch, whether the decoder matched the encoder after it.
std::vector<bool> RunSpans(const std::function<void(size_t, const EncodedFrame&, Decoder&)>& deliver) {
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  EncoderConfig ec;
  ec.stream = Stream();
  ec.packet_interval = 4;
  auto enc = Encoder::Create(ec, &truth);
  EXPECT_TRUE(enc.ok());
  auto dec = Decoder::Create(Stream());
  std::vector<bool> same;
  if (!enc.ok() || !dec.ok()) return same;
  size_t index = 0;
  for (int t = 0; t <= 40; ++t) {
    auto batch = t < 40 ? enc.value()->Encode(ViewOf(Frames()[t])) : enc.value()->Flush();
    EXPECT_TRUE(batch.ok());
    if (!batch.ok()) return same;
    if (batch->empty()) continue;
    for (const EncodedFrame& e : batch.value()) deliver(index++, e, *dec.value());
    same.push_back(dec.value()->picture().pixels == enc.value()->reconstruction().pixels);
  }
  EXPECT_EQ(index, 40u);
  return same;
}

TEST(RoundTripTest, LosingAnInBetweenRecordKeepsStep) {
  // An empty record only advances the in-betweening: reporting it lost
  // (DecodeLost) must leave the decoder in step at the end of the span.
  size_t lost = 0;
  const auto same = RunSpans([&](size_t i, const EncodedFrame& e, Decoder& d) {
    if (e.packet.empty() && i % 3 == 0) {
      d.DecodeLost();
      ++lost;
    } else {
      EXPECT_TRUE(d.Decode(e.packet.data(), e.packet.size()).ok()) << "record " << i;
    }
  });
  ASSERT_GE(same.size(), 9u);
  EXPECT_GT(lost, 3u);
  for (size_t b = 0; b < same.size(); ++b) EXPECT_TRUE(same[b]) << "batch " << b;
}

TEST(RoundTripTest, MissingTailOfSpanResumesFromItsTarget) {
  // The last records of a span never arrive (not even as losses): the next
  // packet starts from where that span was going, so after the next complete
  // span the decoder shows the encoder's picture again.
  const auto same = RunSpans([&](size_t i, const EncodedFrame& e, Decoder& d) {
    if (i == 10 || i == 11) {
      EXPECT_TRUE(e.packet.empty()) << "record " << i << " should be in-between";
      return;  // dropped without a word
    }
    EXPECT_TRUE(d.Decode(e.packet.data(), e.packet.size()).ok()) << "record " << i;
  });
  ASSERT_GE(same.size(), 9u);
  // Batches are frames 0 (keyframe), 1-4, 5-8, 9-12, ...: batch 3 lost its
  // tail, so it ends half-way through its in-betweening.
  EXPECT_FALSE(same[3]) << "the dropped records should have shown";
  for (size_t b = 4; b < same.size(); ++b) EXPECT_TRUE(same[b]) << "batch " << b;
}

TEST(RoundTripTest, MutatedStreamsNeverCrash) {
  // Real packets with a few bytes changed, decoded from the start by a fresh
  // decoder: errors are fine, crashes, hangs and wrong-sized pictures are not.
  // Every kind of record is in it: keyframe, knot packets, a knot refresh,
  // empty records, and RBF-in-time in-betweening.
  const std::unique_ptr<Tracker> tracker = PlainTracker();
  ASSERT_TRUE(tracker);
  EncoderConfig ec;
  ec.stream = Stream();
  ec.stream.inbetween = InbetweenKind::kRbfTime;
  ec.packet_interval = 2;
  auto enc = Encoder::Create(ec, tracker.get());
  ASSERT_TRUE(enc.ok());
  std::vector<std::vector<uint8_t>> packets;
  for (int t = 0; t <= 12; ++t) {
    if (t == 7) enc.value()->RequestKnotRefresh();
    auto batch = t < 12 ? enc.value()->Encode(ViewOf(Frames()[t])) : enc.value()->Flush();
    ASSERT_TRUE(batch.ok());
    for (const EncodedFrame& e : batch.value()) packets.push_back(e.packet);
  }
  ASSERT_EQ(packets.size(), 12u);
  std::string kinds;
  for (const auto& p : packets) kinds += RecordKind(p);
  EXPECT_NE(kinds.find('r'), std::string::npos) << kinds;
  EXPECT_NE(kinds.find('p'), std::string::npos) << kinds;
  std::mt19937 rng(2);
  int errors = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<std::vector<uint8_t>> bad = packets;
    const int n_changes = 1 + trial % 4;
    for (int c = 0; c < n_changes; ++c) {
      // Half the changes hit the keyframe (its knots, header fields or picture).
      std::vector<uint8_t>& p = bad[(rng() % 2) ? 0 : rng() % bad.size()];
      if (p.empty()) continue;
      const size_t at = (trial % 3 == 0 && p.size() > 40) ? rng() % 40 : rng() % p.size();
      p[at] = (rng() % 2) ? static_cast<uint8_t>(rng()) : static_cast<uint8_t>(p[at] ^ (1u << (rng() % 8)));
    }
    auto dec = Decoder::Create(ec.stream);
    ASSERT_TRUE(dec.ok());
    for (const auto& p : bad) {
      errors += !dec.value()->Decode(p.data(), p.size()).ok();
      ASSERT_EQ(dec.value()->picture().width, 240);
      ASSERT_EQ(dec.value()->picture().height, 176);
      ASSERT_EQ(dec.value()->picture().pixels.size(), 240u * 176 * 3);
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("mutated streams: %d packet errors in 300 streams, %.1f s\n", errors, seconds);
  EXPECT_GT(errors, 0);
  EXPECT_LT(seconds, 60.0);
}

TEST(RoundTripTest, DecoderLimits) {
  // Resources are capped: a stream larger than the decoder accepts is
  // refused up front, a view with more knots than allowed is corrupt.
  DecoderConfig small;
  small.max_width = 160;
  small.max_height = 120;
  EXPECT_EQ(Decoder::Create(Stream(), small).status().code(), StatusCode::kInvalidArgument);
  StreamInfo bad = Stream();
  bad.width = 0;
  EXPECT_FALSE(Decoder::Create(bad).ok());
  bad = Stream();
  bad.fps_den = 0;
  EXPECT_FALSE(Decoder::Create(bad).ok());

  TrackerConfig tc;
  tc.detect_face = false;
  tc.max_knots = 60;
  auto tracker = Tracker::Create(tc);
  ASSERT_TRUE(tracker.ok());
  EncoderConfig ec;
  ec.stream = Stream();
  auto enc = Encoder::Create(ec, tracker->get());
  ASSERT_TRUE(enc.ok());
  auto first = enc.value()->Encode(ViewOf(Frames()[0]));
  ASSERT_TRUE(first.ok());
  ASSERT_FALSE(first->empty()) << "the first keyframe is emitted at once";
  const EncodedFrame key = first->front();
  ASSERT_GT(key.knots, 16u);
  DecoderConfig few;
  few.max_knots = 8;
  auto dec = Decoder::Create(Stream(), few);
  ASSERT_TRUE(dec.ok());
  const Status st = dec.value()->Decode(key.packet.data(), key.packet.size());
  EXPECT_EQ(st.code(), StatusCode::kCorrupt) << st.message();
  EXPECT_FALSE(dec.value()->has_view());
  // A fresh decoder shows black, and a loss before any keyframe keeps it so.
  auto fresh = Decoder::Create(Stream());
  ASSERT_TRUE(fresh.ok());
  fresh.value()->DecodeLost();
  const auto& px = fresh.value()->picture().pixels;
  EXPECT_TRUE(std::all_of(px.begin(), px.end(), [](uint8_t v) { return v == 0; }));
}

TEST(RoundTripTest, EncoderRefusesBadConfigAndFrames) {
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  EncoderConfig ec;
  ec.stream = Stream();
  EXPECT_FALSE(Encoder::Create(ec, nullptr).ok());
  EncoderConfig c = ec;
  c.border_per_edge = 1;
  EXPECT_FALSE(Encoder::Create(c, &truth).ok());
  c = ec;
  c.quant_step = 65;
  EXPECT_FALSE(Encoder::Create(c, &truth).ok());
  c = ec;
  c.keyframe_quality = 0;
  EXPECT_FALSE(Encoder::Create(c, &truth).ok());
  for (double d : {-1.0, std::numeric_limits<double>::quiet_NaN(), 1e8}) {
    c = ec;
    c.expected_duration_s = d;
    EXPECT_FALSE(Encoder::Create(c, &truth).ok()) << d;
  }
  for (double l : {-1.0, std::numeric_limits<double>::quiet_NaN(), 1e7}) {
    c = ec;
    c.knot_rd_lambda = l;
    EXPECT_FALSE(Encoder::Create(c, &truth).ok()) << "lambda " << l;
    c = ec;
    c.min_update_interval_s = l;
    EXPECT_FALSE(Encoder::Create(c, &truth).ok()) << "update interval " << l;
  }
  for (int passes : {0, -1, kMaxKnotSearchPasses + 1}) {
    c = ec;
    c.knot_search_passes = passes;
    EXPECT_FALSE(Encoder::Create(c, &truth).ok()) << "knot search passes " << passes;
  }
  c = ec;
  c.keyframe_codec = static_cast<KeyframeCodec>(7);
  EXPECT_FALSE(Encoder::Create(c, &truth).ok());
  c = ec;
  c.stream.width = 8;
  EXPECT_FALSE(Encoder::Create(c, &truth).ok());
  auto enc = Encoder::Create(ec, &truth);
  ASSERT_TRUE(enc.ok());
  const cv::Mat wrong(100, 100, CV_8UC3, cv::Scalar(0, 0, 0));
  EXPECT_EQ(enc.value()->Encode(ViewOf(wrong)).status().code(), StatusCode::kInvalidArgument);
  EXPECT_FALSE(enc.value()->Encode(FrameView{}).ok());
}

TEST(RoundTripTest, EveryEncoderSettingOutOfRangeOrNaNIsRefused) {
  // Four fields used to go unchecked: a NaN scene_cut_threshold turned cut
  // detection off (no change is > NaN), a NaN min_keyframe_interval_s or
  // first_keyframe_seconds left keyframe budgets NaN.
  const SyntheticClip clip;
  GroundTruthKnots truth(&clip);
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = HUGE_VAL;
  using Spoil = std::function<void(EncoderConfig*)>;
  std::vector<std::pair<std::string, Spoil>> bad;
  using Set = std::function<void(EncoderConfig*, double)>;
  auto each = [&](const char* name, std::initializer_list<double> values, Set set) {
    for (double v : values)
      bad.emplace_back(std::string(name) + " " + std::to_string(v), [=](EncoderConfig* c) { set(c, v); });
  };
  each("target_kbps", {nan, inf, -inf, 1e6}, [](EncoderConfig* c, double v) { c->target_kbps = v; });
  each("keyframe_quality", {0, 101}, [](EncoderConfig* c, double v) { c->keyframe_quality = int(v); });
  each("border_per_edge", {1, 65}, [](EncoderConfig* c, double v) { c->border_per_edge = int(v); });
  each("quant_step", {-1, 65}, [](EncoderConfig* c, double v) { c->quant_step = int(v); });
  each("min_keyframe_interval_s", {-1, nan, inf, 3601},
       [](EncoderConfig* c, double v) { c->min_keyframe_interval_s = v; });
  each("scene_cut_threshold", {-1, nan, inf, 2e9}, [](EncoderConfig* c, double v) { c->scene_cut_threshold = v; });
  each("refresh_error", {-1, nan, inf, 2e9}, [](EncoderConfig* c, double v) { c->refresh_error = v; });
  each("expected_duration_s", {-1, nan, 1e8}, [](EncoderConfig* c, double v) { c->expected_duration_s = v; });
  each("first_keyframe_seconds", {-1, nan, inf, 3601},
       [](EncoderConfig* c, double v) { c->first_keyframe_seconds = v; });
  each("packet_interval", {-1, 17}, [](EncoderConfig* c, double v) { c->packet_interval = int(v); });
  each("knot_rd_lambda", {-1, nan, 1e7}, [](EncoderConfig* c, double v) { c->knot_rd_lambda = v; });
  each("knot_bits_per_frame", {-1, nan, 2e6}, [](EncoderConfig* c, double v) { c->knot_bits_per_frame = v; });
  each("face_weight", {0.5, nan, 17}, [](EncoderConfig* c, double v) { c->face_weight = v; });
  each("knot_search_passes", {0, kMaxKnotSearchPasses + 1},
       [](EncoderConfig* c, double v) { c->knot_search_passes = int(v); });
  each("min_update_interval_s", {-1, nan, 3601}, [](EncoderConfig* c, double v) { c->min_update_interval_s = v; });
  each("view_candidates", {-1, kMaxViews + 1}, [](EncoderConfig* c, double v) { c->view_candidates = int(v); });
  each("switch_gain", {-0.1, 1, nan}, [](EncoderConfig* c, double v) { c->switch_gain = v; });
  each("knot_refresh_s", {-1, nan, 3601}, [](EncoderConfig* c, double v) { c->knot_refresh_s = v; });
  bad.emplace_back("keyframe_codec 7", [](EncoderConfig* c) { c->keyframe_codec = static_cast<KeyframeCodec>(7); });
  bad.emplace_back("view_ranking 7", [](EncoderConfig* c) { c->view_ranking = static_cast<ViewRanking>(7); });
  for (const auto& [name, spoil] : bad) {
    EncoderConfig c;
    c.stream = Stream();
    spoil(&c);
    auto enc = Encoder::Create(c, &truth);
    EXPECT_FALSE(enc.ok()) << name;
    if (!enc.ok()) {
      EXPECT_EQ(enc.status().code(), StatusCode::kInvalidArgument) << name;
    }
  }
  // The ends of the ranges are taken (refresh_error 1e9 is how a test asks for one view).
  std::vector<std::pair<std::string, Spoil>> edges = {
      {"defaults", [](EncoderConfig*) {}},
      {"fixed quality", [](EncoderConfig* c) { c->target_kbps = -1; }},
      {"intervals 0", [](EncoderConfig* c) { c->min_keyframe_interval_s = 0, c->first_keyframe_seconds = 0; }},
      {"intervals 3600", [](EncoderConfig* c) { c->min_keyframe_interval_s = 3600, c->first_keyframe_seconds = 3600; }},
      {"thresholds 0", [](EncoderConfig* c) { c->scene_cut_threshold = 0, c->refresh_error = 0; }},
      {"thresholds 1e9", [](EncoderConfig* c) { c->scene_cut_threshold = 1e9, c->refresh_error = 1e9; }},
  };
  for (const auto& [name, set] : edges) {
    EncoderConfig c;
    c.stream = Stream();
    set(&c);
    auto enc = Encoder::Create(c, &truth);
    EXPECT_TRUE(enc.ok()) << name << ": " << enc.status().message();
  }
}

}  // namespace
}  // namespace knotcast
