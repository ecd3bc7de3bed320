// The tracker against the synthetic clip's ground truth: accuracy after 60
// frames, lost knots repaired in place, reseeding, and a missing face cascade.
#include "knotcast/tracker.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <limits>

#include <opencv2/imgproc.hpp>

#include "knotcast/face_match.h"
#include "face_detect.h"
#include "synthetic_clip.h"
#include "video_io.h"

namespace knotcast {
namespace {

using demo::SyntheticClip;
using demo::ViewOf;

std::unique_ptr<Tracker> MakeTracker(TrackerConfig config = {}) {
  config.detect_face = false;
  auto t = Tracker::Create(config);
  EXPECT_TRUE(t.ok()) << t.status().message();
  return t.ok() ? std::move(t).value() : nullptr;
}

double Median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

struct Errors {
  std::vector<double> all, repaired, good;
};

Errors ErrorsAt(const SyntheticClip& clip, int t, const std::vector<cv::Point2d>& origins, const KnotSet& set) {
  Errors e;
  for (size_t i = 0; i < origins.size(); ++i) {
    const cv::Point2d truth = clip.Forward(t, origins[i]);
    const double d = std::hypot(set.knots[i].x - truth.x, set.knots[i].y - truth.y);
    e.all.push_back(d);
    (set.repaired[i] ? e.repaired : e.good).push_back(d);
  }
  return e;
}

TEST(SyntheticClipTest, ForwardAndInverseAgree) {
  const SyntheticClip clip;
  double worst = 0, moved = 0;
  for (int t : {0, 1, 17, 30, 60}) {
    for (double y = -10; y < clip.height() + 10; y += 13.7)
      for (double x = -10; x < clip.width() + 10; x += 11.3) {
        const cv::Point2d q = clip.Forward(t, clip.Inverse(t, {x, y}));
        worst = std::max(worst, std::hypot(q.x - x, q.y - y));
        if (t == 60) moved = std::max(moved, std::hypot(clip.Inverse(t, {x, y}).x - x, clip.Inverse(t, {x, y}).y - y));
      }
  }
  EXPECT_LT(worst, 1e-9);
  EXPECT_GT(moved, 4.0) << "the clip should move several pixels by frame 60";
  // Frame 0 is undeformed.
  EXPECT_NEAR(clip.Forward(0, {12.5, 40.25}).x, 12.5, 1e-12);
  EXPECT_NEAR(clip.Forward(0, {12.5, 40.25}).y, 40.25, 1e-12);
}

TEST(SyntheticClipTest, FramesShowTheTextureWhereForwardSays) {
  // Without noise, a small patch around p in frame 0 matches the patch
  // around Forward(t, p) in frame t, sampled through the map.
  const SyntheticClip clip;
  const cv::Mat f0 = clip.Frame(0, false), f40 = clip.Frame(40, false);
  double sum = 0, frozen = 0;
  int n = 0;
  for (int y = 30; y < 150; y += 7)
    for (int x = 30; x < 210; x += 7) {
      const cv::Point2d q = clip.Forward(40, {double(x), double(y)});
      cv::Mat px;
      cv::getRectSubPix(f40, {1, 1}, cv::Point2f(float(q.x), float(q.y)), px);
      for (int c = 0; c < 3; ++c) {
        sum += std::abs(double(px.at<cv::Vec3b>(0, 0)[c]) - f0.at<cv::Vec3b>(y, x)[c]);
        frozen += std::abs(double(f40.at<cv::Vec3b>(y, x)[c]) - f0.at<cv::Vec3b>(y, x)[c]);
      }
      n += 3;
    }
  EXPECT_LT(sum / n, 2.0);
  EXPECT_GT(frozen / n, 10.0);
  // Noise: about 2 grey levels, different in every frame, deterministic.
  const cv::Mat noisy = clip.Frame(40);
  cv::Mat diff;
  cv::subtract(noisy, f40, diff, cv::noArray(), CV_32F);
  cv::Scalar mean, dev;
  cv::meanStdDev(diff.reshape(1), mean, dev);
  EXPECT_NEAR(dev[0], 2.0, 0.3);
  EXPECT_EQ(cv::norm(clip.Frame(40), noisy, cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(clip.Frame(41), clip.Frame(41, false), cv::NORM_L1), 0.0);
}

TEST(TrackerTest, MedianErrorAfter60FramesIsSubpixel) {
  const SyntheticClip clip;
  auto tracker = MakeTracker();
  ASSERT_TRUE(tracker);
  EXPECT_TRUE(tracker->warning().empty());
  auto seed = tracker->Reseed(ViewOf(clip.Frame(0)));
  ASSERT_TRUE(seed.ok()) << seed.status().message();
  ASSERT_GE(seed->knots.size(), 24u);
  const uint32_t generation = seed->generation;
  std::vector<cv::Point2d> origins;
  for (const Knot& k : seed->knots) origins.emplace_back(k.x, k.y);
  KnotSet set;
  for (int t = 1; t <= 60; ++t) {
    auto r = tracker->Track(ViewOf(clip.Frame(t)));
    ASSERT_TRUE(r.ok()) << r.status().message();
    set = std::move(r).value();
    ASSERT_EQ(set.generation, generation) << "the tracker reseeded at frame " << t << " on a smooth clip";
    ASSERT_EQ(set.knots.size(), origins.size());
    ASSERT_EQ(set.repaired.size(), origins.size());
  }
  const Errors e = ErrorsAt(clip, 60, origins, set);
  if (getenv("DEBUG_TRACKER"))
    for (size_t i = 0; i < origins.size(); ++i)
      std::printf("knot %zu at (%.1f,%.1f) -> (%.1f,%.1f): error %.3f\n", i, origins[i].x, origins[i].y, set.knots[i].x,
                  set.knots[i].y, e.all[i]);
  const double median = Median(e.all);
  // Knots whose true position stays a half window (10 px) inside the frame
  // in every frame: the tracker can see all of their surroundings.
  std::vector<double> interior;
  for (size_t i = 0; i < origins.size(); ++i) {
    bool inside = true;
    for (int t = 0; t <= 60; ++t) {
      const cv::Point2d q = clip.Forward(t, origins[i]);
      inside &= q.x >= 10 && q.y >= 10 && q.x <= clip.width() - 11 && q.y <= clip.height() - 11;
    }
    if (inside) interior.push_back(e.all[i]);
  }
  std::sort(interior.begin(), interior.end());
  ASSERT_GE(interior.size(), origins.size() / 2);
  const double p90 = interior[interior.size() * 9 / 10];
  RecordProperty("median_error_px", std::to_string(median));
  std::printf("tracker: %zu knots, median error after 60 frames %.3f px; %zu interior knots: 90th percentile %.3f px, "
              "max %.3f px\n", e.all.size(), median, interior.size(), p90, interior.back());
  EXPECT_LE(median, 0.3) << "issue requirement: median error <= 0.3 px after 60 frames";
  // Not only the median: knots away from the frame edge all stay sub-pixel.
  EXPECT_LE(p90, 0.3);
  EXPECT_LE(interior.back(), 1.0);
}

// Tracks the clip's frames 0..last, each passed through `spoil` first, and
// returns the knots' errors against the ground truth at the last frame.
template <typename Spoil>
std::vector<double> TrackedErrors(const SyntheticClip& clip, TrackerConfig config, int last, Spoil spoil) {
  auto tracker = MakeTracker(config);
  EXPECT_TRUE(tracker);
  if (!tracker) return {};
  auto seed = tracker->Reseed(ViewOf(clip.Frame(0)));
  EXPECT_TRUE(seed.ok());
  std::vector<cv::Point2d> origins;
  for (const Knot& k : seed->knots) origins.emplace_back(k.x, k.y);
  KnotSet set;
  for (int t = 1; t <= last; ++t) {
    cv::Mat frame = clip.Frame(t);
    spoil(t, &frame);
    auto r = tracker->Track(ViewOf(frame));
    EXPECT_TRUE(r.ok());
    EXPECT_EQ(r->generation, seed->generation) << "frame " << t;
    set = std::move(r).value();
  }
  return ErrorsAt(clip, last, origins, set).all;
}

double Mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0 : s / v.size();
}

// Before / after: repair from the RBF motion field with outliers, against
// the nearest-neighbour repair without them, on three spoiled clips.
TEST(TrackerTest, RbfRepairLowersTheTrackingError) {
  const SyntheticClip clip;
  TrackerConfig neighbours, rbf;
  neighbours.repair = TrackerConfig::Repair::kNeighbours;
  rbf.repair = TrackerConfig::Repair::kRbf;
  struct Case {
    const char* name;
    std::function<void(int, cv::Mat*)> spoil;
  };
  // A textured ball flies across the scene from frame 5 to 45: knots it
  // passes over follow it (its texture fools the forward-backward check).
  auto ball = [](int t, cv::Mat* f) {
    if (t < 5 || t > 45) return;
    const cv::Point c(-20 + (t - 5) * 7, 70 + (t - 5));
    cv::circle(*f, c, 18, cv::Scalar(40, 200, 90), cv::FILLED);
    for (int k = -18; k <= 18; k += 6) cv::line(*f, c + cv::Point(k, -18), c + cv::Point(k, 18), cv::Scalar(250, 30, 60), 2);
    cv::circle(*f, c, 18, cv::Scalar(0, 0, 0), 2);
  };
  // A flat patch from frame 10 on (lost knots, as in the test below).
  auto flat = [&clip](int t, cv::Mat* f) {
    if (t < 10) return;
    const cv::Rect block(120, 40, 90, 80);
    for (int y = 0; y < f->rows; ++y)
      for (int x = 0; x < f->cols; ++x) {
        const cv::Point2d p = clip.Inverse(t, cv::Point2d(x, y));
        if (block.contains(cv::Point(int(std::floor(p.x)), int(std::floor(p.y)))))
          f->at<cv::Vec3b>(y, x) = cv::Vec3b(128, 128, 128);
      }
  };
  // Bursts of heavy sensor noise every 7th frame.
  auto bursts = [](int t, cv::Mat* f) {
    if (t % 7) return;
    cv::Mat noise(f->size(), CV_16SC3);
    cv::randn(noise, cv::Scalar::all(0), cv::Scalar::all(25));
    cv::Mat wide;
    f->convertTo(wide, CV_16SC3);
    wide += noise;
    wide.convertTo(*f, CV_8UC3);
  };
  const Case cases[] = {{"textured ball", ball}, {"flat patch", flat}, {"noise bursts", bursts}};
  for (const Case& c : cases) {
    const std::vector<double> before = TrackedErrors(clip, neighbours, 60, c.spoil);
    const std::vector<double> after = TrackedErrors(clip, rbf, 60, c.spoil);
    ASSERT_FALSE(HasFailure());
    std::sort(const_cast<std::vector<double>&>(before).begin(), const_cast<std::vector<double>&>(before).end());
    std::sort(const_cast<std::vector<double>&>(after).begin(), const_cast<std::vector<double>&>(after).end());
    const size_t p90 = before.size() * 9 / 10;
    std::printf("tracker, %s, error at frame 60: neighbours mean %.3f px p90 %.3f max %.2f; rbf mean %.3f px p90 %.3f max %.2f\n",
                c.name, Mean(before), before[p90], before.back(), Mean(after), after[p90], after.back());
    ::testing::Test::RecordProperty(std::string(c.name) + "_before", std::to_string(Mean(before)));
    ::testing::Test::RecordProperty(std::string(c.name) + "_after", std::to_string(Mean(after)));
    EXPECT_LE(Mean(after), Mean(before) * 1.02) << c.name;
    if (c.name == std::string("textured ball")) {
      EXPECT_LT(Mean(after), 0.25 * Mean(before)) << "knots dragged by the ball are outliers of the field";
    }
  }
}

TEST(TrackerTest, LostKnotsAreRepairedNotDropped) {
  // From frame 10 on, a block of the scene turns flat (a patch of the face
  // in deep shadow; the block moves with the scene): knots deep inside it
  // have nothing to track and are lost in every frame. They must be flagged,
  // kept in place in the set, and carried along with their neighbours' motion.
  const SyntheticClip clip;
  auto tracker = MakeTracker();
  ASSERT_TRUE(tracker);
  const cv::Rect block(120, 40, 90, 80);
  const cv::Rect deep(block.x + 14, block.y + 14, block.width - 28, block.height - 28);  // window 21 fully inside
  auto seed = tracker->Reseed(ViewOf(clip.Frame(0)));
  ASSERT_TRUE(seed.ok());
  std::vector<cv::Point2d> origins;
  std::vector<size_t> deep_knots;
  size_t under_block = 0;
  for (size_t i = 0; i < seed->knots.size(); ++i) {
    const Knot& k = seed->knots[i];
    origins.emplace_back(k.x, k.y);
    under_block += block.contains(cv::Point(int(k.x), int(k.y)));
    if (deep.contains(cv::Point(int(k.x), int(k.y)))) deep_knots.push_back(i);
  }
  ASSERT_GE(deep_knots.size(), 1u) << "the test needs knots deep under the occluder";
  ASSERT_LT(under_block * 2, origins.size()) << "the occluder must not take half the knots";
  const uint32_t generation = seed->generation;
  std::vector<double> repaired_errors, hold_errors;
  std::vector<Knot> at_loss;
  for (int t = 1; t <= 40; ++t) {
    cv::Mat frame = clip.Frame(t);
    if (t >= 10) {
      for (int y = 0; y < frame.rows; ++y)
        for (int x = 0; x < frame.cols; ++x) {
          const cv::Point2d p = clip.Inverse(t, cv::Point2d(x, y));
          if (block.contains(cv::Point(int(std::floor(p.x)), int(std::floor(p.y)))))
            frame.at<cv::Vec3b>(y, x) = cv::Vec3b(128, 128, 128);
        }
    }
    auto r = tracker->Track(ViewOf(frame));
    ASSERT_TRUE(r.ok());
    ASSERT_EQ(r->generation, generation) << "frame " << t;
    ASSERT_EQ(r->knots.size(), origins.size()) << "frame " << t << ": knots dropped or added without a new generation";
    ASSERT_EQ(r->repaired.size(), origins.size());
    size_t repaired = 0;
    for (size_t i = 0; i < origins.size(); ++i) {
      ASSERT_TRUE(std::isfinite(r->knots[i].x) && std::isfinite(r->knots[i].y));
      ASSERT_GE(r->knots[i].x, 0.f);
      ASSERT_LE(r->knots[i].x, clip.width() - 1.f);
      ASSERT_GE(r->knots[i].y, 0.f);
      ASSERT_LE(r->knots[i].y, clip.height() - 1.f);
      ASSERT_LE(r->repaired[i], 1);
      repaired += r->repaired[i];
    }
    if (t < 10) {
      EXPECT_EQ(repaired, 0u) << "frame " << t << " has no occlusion";
    } else {
      for (size_t i : deep_knots) EXPECT_EQ(r->repaired[i], 1) << "frame " << t << ": knot " << i << " under the block";
    }
    if (t == 9) at_loss = r->knots;
    if (t == 40) {
      repaired_errors = ErrorsAt(clip, t, origins, r.value()).repaired;
      for (size_t i : deep_knots) {
        const cv::Point2d truth = clip.Forward(t, origins[i]);
        hold_errors.push_back(std::hypot(at_loss[i].x - truth.x, at_loss[i].y - truth.y));
      }
    }
  }
  // A repaired knot follows the motion of its neighbours. Over 30 frames of
  // a non-rigid motion it drifts (measured: 2.3 px), but it must stay far
  // closer to the truth than a knot that stood still (measured: 10.3 px).
  ASSERT_FALSE(repaired_errors.empty());
  const double median = Median(repaired_errors);
  std::printf("tracker: %zu knots under the occluder (%zu deep), median error of the repaired ones %.2f px "
              "(%.2f px had they stood still)\n", under_block, deep_knots.size(), median, Median(hold_errors));
  EXPECT_LT(median, 3.0);
  EXPECT_LT(median, 0.35 * Median(hold_errors));
}

TEST(TrackerTest, ReseedOnCutChangesGeneration) {
  const SyntheticClip a;
  demo::ClipConfig other;
  other.seed = 777;
  const SyntheticClip b(other);
  auto tracker = MakeTracker();
  ASSERT_TRUE(tracker);
  auto s0 = tracker->Reseed(ViewOf(a.Frame(0)));
  ASSERT_TRUE(s0.ok());
  for (int t = 1; t <= 3; ++t) {
    auto r = tracker->Track(ViewOf(a.Frame(t)));
    ASSERT_TRUE(r.ok());
    EXPECT_EQ(r->generation, s0->generation);
  }
  // The encoder reseeds on a scene cut.
  auto s1 = tracker->Reseed(ViewOf(b.Frame(0)));
  ASSERT_TRUE(s1.ok());
  EXPECT_NE(s1->generation, s0->generation);
  EXPECT_FALSE(s1->knots.empty());
  EXPECT_EQ(s1->repaired.size(), s1->knots.size());
  EXPECT_TRUE(std::none_of(s1->repaired.begin(), s1->repaired.end(), [](uint8_t v) { return v != 0; }));
  // Tracking straight into a cut loses most knots: the tracker replaces the
  // set by itself and says so with a new generation.
  auto r = tracker->Track(ViewOf(a.Frame(10)));
  ASSERT_TRUE(r.ok());
  EXPECT_NE(r->generation, s1->generation);
}

TEST(TrackerTest, DarkPictureStillGetsTheKnotsAskedFor) {
  // A dim, low-contrast picture with four bright corners: the strong corners
  // alone are far fewer than asked for; weaker ones make up the rest.
  demo::ClipConfig dim;
  dim.noise_sigma = 0.3;
  cv::Mat frame = SyntheticClip(dim).Frame(0);
  frame = frame * 0.25;  // texture of about 11 grey levels against corners of 255
  for (const cv::Point p : {cv::Point(40, 40), cv::Point(180, 40), cv::Point(40, 130), cv::Point(180, 130)})
    cv::rectangle(frame, p, p + cv::Point(12, 12), cv::Scalar(255, 255, 255), -1);
  for (int knots : {48, 64}) {
    TrackerConfig c;
    c.max_knots = knots;
    auto tracker = MakeTracker(c);
    ASSERT_TRUE(tracker);
    auto s = tracker->Reseed(ViewOf(frame));
    ASSERT_TRUE(s.ok());
    EXPECT_EQ(s->knots.size(), size_t(knots));
  }
}

TEST(TrackerTest, MissingCascadeWarnsAndStillWorks) {
  TrackerConfig config;
  config.detect_face = true;
  config.face_cascade = "/nonexistent.xml";
  auto t = Tracker::Create(config);
  ASSERT_TRUE(t.ok()) << t.status().message();
  Tracker& tracker = *t.value();
  EXPECT_FALSE(tracker.warning().empty());
  EXPECT_NE(tracker.warning().find("/nonexistent.xml"), std::string::npos) << tracker.warning();
  const SyntheticClip clip;
  auto s = tracker.Reseed(ViewOf(clip.Frame(0)));
  ASSERT_TRUE(s.ok()) << s.status().message();
  EXPECT_GE(s->knots.size(), 24u);
  EXPECT_EQ(tracker.face().width, 0);
  for (int i = 1; i <= 5; ++i) {
    auto r = tracker.Track(ViewOf(clip.Frame(i)));
    ASSERT_TRUE(r.ok());
    EXPECT_EQ(r->knots.size(), s->knots.size());
  }
}

TEST(TrackerTest, DefaultCascadeLoads) {
  if (!std::ifstream(DefaultFaceCascadePath()).good()) GTEST_SKIP() << "opencv-data is not installed";
  auto t = Tracker::Create(TrackerConfig{});
  ASSERT_TRUE(t.ok());
  EXPECT_TRUE(t.value()->warning().empty()) << t.value()->warning();
}

TEST(TrackerTest, KnotsSeededOnTheFaceAreFlagged) {
  // Megamind.avi's frame 10 has a face: about face_share of the knots are
  // seeded on it (the detector's box a little enlarged) and flagged, the
  // rest are not, and the flags stay with the knots as they are tracked.
  // Without a face nothing is flagged.
  const std::string clip = "/usr/share/doc/opencv-doc/examples/data/Megamind.avi";
  if (!std::ifstream(DefaultFaceCascadePath()).good() || !std::ifstream(clip).good())
    GTEST_SKIP() << "opencv-data or opencv-doc is not installed";
  auto video = demo::VideoSource::Open(clip);
  ASSERT_TRUE(video.ok()) << video.status().message();
  cv::Mat frame;
  for (int i = 0; i <= 10; ++i) ASSERT_TRUE(video.value()->Read(&frame));  // past the opening cut
  TrackerConfig config;
  config.max_knots = 64;
  auto t = Tracker::Create(config);
  ASSERT_TRUE(t.ok());
  Tracker& tracker = *t.value();
  auto s = tracker.Reseed(ViewOf(frame));
  ASSERT_TRUE(s.ok()) << s.status().message();
  const FaceBox face = tracker.face();
  ASSERT_GT(face.width, 0) << "no face found in Megamind.avi's frame 10";
  ASSERT_EQ(s->on_face.size(), s->knots.size());
  size_t flagged = 0;
  for (size_t i = 0; i < s->knots.size(); ++i) {
    const Knot& k = s->knots[i];
    const bool inside = k.x >= face.x - face.width / 4.0 && k.x <= face.x + face.width * 1.25 &&
                        k.y >= face.y - face.height / 4.0 && k.y <= face.y + face.height * 1.25;
    if (s->on_face[i]) {
      ++flagged;
      EXPECT_TRUE(inside) << "knot " << i << " at " << k.x << "," << k.y << " is flagged off the face";
    }
  }
  EXPECT_GE(flagged, size_t(0.4 * s->knots.size()));
  EXPECT_LE(flagged, size_t(0.7 * s->knots.size()));
  EXPECT_LT(flagged, s->knots.size());
  ASSERT_TRUE(video.value()->Read(&frame));
  auto next = tracker.Track(ViewOf(frame));
  ASSERT_TRUE(next.ok());
  EXPECT_EQ(next->generation, s->generation);
  EXPECT_EQ(next->on_face, s->on_face);

  TrackerConfig no_face;
  no_face.detect_face = false;
  auto plain = Tracker::Create(no_face);
  ASSERT_TRUE(plain.ok());
  auto p = plain.value()->Reseed(ViewOf(frame));
  ASSERT_TRUE(p.ok());
  EXPECT_EQ(p->on_face, std::vector<uint8_t>(p->knots.size(), 0));
}

TEST(TrackerTest, BadConfigAndFramesAreErrors) {
  TrackerConfig c;
  c.max_knots = 3;
  EXPECT_FALSE(Tracker::Create(c).ok());
  c = TrackerConfig{};
  c.window = 4;
  EXPECT_FALSE(Tracker::Create(c).ok());
  c = TrackerConfig{};
  c.face_share = 2;
  EXPECT_FALSE(Tracker::Create(c).ok());
  auto tracker = MakeTracker();
  ASSERT_TRUE(tracker);
  EXPECT_FALSE(tracker->Track(FrameView{}).ok());
  const cv::Mat tiny(8, 8, CV_8UC3, cv::Scalar(1, 2, 3));
  EXPECT_FALSE(tracker->Reseed(ViewOf(tiny)).ok());
}

TEST(TrackerTest, EverySettingOutOfRangeOrNaNIsRefused) {
  // A corner quality of 0 used to be taken, and OpenCV then threw out of Reseed.
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<std::pair<const char*, std::function<void(TrackerConfig*)>>> bad = {
      {"max_knots 3", [](TrackerConfig* c) { c->max_knots = 3; }},
      {"max_knots kMaxKnots + 1", [](TrackerConfig* c) { c->max_knots = kMaxKnots + 1; }},
      {"face_share -0.1", [](TrackerConfig* c) { c->face_share = -0.1; }},
      {"face_share NaN", [&](TrackerConfig* c) { c->face_share = nan; }},
      {"pyramid_levels -1", [](TrackerConfig* c) { c->pyramid_levels = -1; }},
      {"pyramid_levels 7", [](TrackerConfig* c) { c->pyramid_levels = 7; }},
      {"window 4", [](TrackerConfig* c) { c->window = 4; }},
      {"window 64", [](TrackerConfig* c) { c->window = 64; }},
      {"max_fb_error 0", [](TrackerConfig* c) { c->max_fb_error = 0; }},
      {"max_fb_error -1", [](TrackerConfig* c) { c->max_fb_error = -1; }},
      {"max_fb_error NaN", [&](TrackerConfig* c) { c->max_fb_error = nan; }},
      {"max_fb_error inf", [](TrackerConfig* c) { c->max_fb_error = HUGE_VAL; }},
      {"reseed_fraction -0.1", [](TrackerConfig* c) { c->reseed_fraction = -0.1; }},
      {"reseed_fraction 1.5", [](TrackerConfig* c) { c->reseed_fraction = 1.5; }},
      {"reseed_fraction NaN", [&](TrackerConfig* c) { c->reseed_fraction = nan; }},
      {"quality_level 0", [](TrackerConfig* c) { c->quality_level = 0; }},
      {"quality_level -0.01", [](TrackerConfig* c) { c->quality_level = -0.01; }},
      {"quality_level 1e-300", [](TrackerConfig* c) { c->quality_level = 1e-300; }},
      {"quality_level 1.5", [](TrackerConfig* c) { c->quality_level = 1.5; }},
      {"quality_level NaN", [&](TrackerConfig* c) { c->quality_level = nan; }},
      {"repair 7", [](TrackerConfig* c) { c->repair = static_cast<TrackerConfig::Repair>(7); }},
      {"outlier_min_px -1", [](TrackerConfig* c) { c->outlier_min_px = -1; }},
      {"outlier_min_px NaN", [&](TrackerConfig* c) { c->outlier_min_px = nan; }},
      {"outlier_spread 0", [](TrackerConfig* c) { c->outlier_spread = 0; }},
      {"outlier_spread NaN", [&](TrackerConfig* c) { c->outlier_spread = nan; }},
  };
  for (const auto& [name, spoil] : bad) {
    TrackerConfig c;
    c.detect_face = false;
    spoil(&c);
    auto t = Tracker::Create(c);
    EXPECT_FALSE(t.ok()) << name;
    if (t.ok()) continue;
    EXPECT_EQ(t.status().code(), StatusCode::kInvalidArgument) << name;
  }
  // The ends of the documented ranges are taken and seed without an exception.
  const SyntheticClip clip;
  const std::vector<std::pair<const char*, std::function<void(TrackerConfig*)>>> edges = {
      {"defaults", [](TrackerConfig*) {}},
      {"quality_level 1", [](TrackerConfig* c) { c->quality_level = 1; }},
      {"quality_level 1e-6", [](TrackerConfig* c) { c->quality_level = 1e-6; }},
      {"reseed_fraction 0", [](TrackerConfig* c) { c->reseed_fraction = 0; }},
      {"reseed_fraction 1", [](TrackerConfig* c) { c->reseed_fraction = 1; }},
      {"window 6 (rounded up to odd)", [](TrackerConfig* c) { c->window = 6; }},
      {"repair kNeighbours", [](TrackerConfig* c) { c->repair = TrackerConfig::Repair::kNeighbours; }},
  };
  for (const auto& [name, set] : edges) {
    TrackerConfig c;
    set(&c);
    auto tracker = MakeTracker(c);
    ASSERT_TRUE(tracker) << name;
    Result<KnotSet> s = InvalidArgument("not run");
    EXPECT_NO_THROW(s = tracker->Reseed(ViewOf(clip.Frame(0)))) << name;
    EXPECT_TRUE(s.ok()) << name << ": " << s.status().message();
  }
}

TEST(TrackerTest, RespectsMaxKnotsAndMargin) {
  const SyntheticClip clip;
  for (int n : {4, 16, 48, 120}) {
    TrackerConfig c;
    c.max_knots = n;
    auto tracker = MakeTracker(c);
    ASSERT_TRUE(tracker);
    auto s = tracker->Reseed(ViewOf(clip.Frame(0)));
    ASSERT_TRUE(s.ok());
    EXPECT_LE(s->knots.size(), size_t(n));
    EXPECT_GE(s->knots.size(), std::min<size_t>(n, 24));
    for (const Knot& k : s->knots) {
      EXPECT_GE(k.x, 4.f);
      EXPECT_GE(k.y, 4.f);
      EXPECT_LE(k.x, clip.width() - 4.f);
      EXPECT_LE(k.y, clip.height() - 4.f);
    }
  }
}

TEST(FaceMatchTest, AFileThatIsNotACascadeIsAnError) {
  // OpenCV's cascade loader throws on a file that does not parse; that must
  // come back as a Status, for the face cascade and the eye cascade alike.
  const std::string text = ::testing::TempDir() + "knotcast_not_a_cascade.txt";
  std::ofstream(text) << "this is a text file, not a Haar cascade\n";
  const SyntheticClip clip;
  const cv::Mat frame = clip.Frame(0);
  const std::vector<Knot> knots = {{10, 10}, {20, 20}};
  FaceMatchConfig config;
  config.face_cascade = text;
  Result<FaceMatch> m = InvalidArgument("not run");
  EXPECT_NO_THROW(m = MatchFaceKnots(ViewOf(frame), knots, ViewOf(frame), config));
  EXPECT_EQ(m.status().code(), StatusCode::kInvalidArgument) << m.status().message();
  if (std::ifstream(DefaultFaceCascadePath()).good()) {
    config = FaceMatchConfig{};
    config.eye_cascade = text;  // no face in the clip either: an error, not an exception
    EXPECT_NO_THROW(m = MatchFaceKnots(ViewOf(frame), knots, ViewOf(frame), config));
    EXPECT_FALSE(m.ok());
  }
  std::remove(text.c_str());
}

}  // namespace
}  // namespace knotcast

TEST(FaceDetectTest, EqualFacesAreChosenByPositionWhateverTheirOrder) {
  // detectMultiScale lists faces in its threads' order: of two of the same
  // area the choice must not follow it (found in review; a tie in theory).
  const std::vector<cv::Rect> a = {cv::Rect(100, 40, 50, 50), cv::Rect(10, 40, 50, 50), cv::Rect(0, 0, 40, 40),
                                   cv::Rect(60, 20, 50, 50)};
  std::vector<cv::Rect> b(a.rbegin(), a.rend());
  EXPECT_EQ(knotcast::PickLargestFace(a), cv::Rect(60, 20, 50, 50));  // the highest of the three largest
  EXPECT_EQ(knotcast::PickLargestFace(b), cv::Rect(60, 20, 50, 50));
  const std::vector<cv::Rect> row = {cv::Rect(100, 20, 50, 50), cv::Rect(10, 20, 50, 50)};
  EXPECT_EQ(knotcast::PickLargestFace(row), cv::Rect(10, 20, 50, 50));  // then the leftmost
  EXPECT_EQ(knotcast::PickLargestFace({row[1], row[0]}), cv::Rect(10, 20, 50, 50));
  EXPECT_EQ(knotcast::PickLargestFace({cv::Rect(0, 0, 20, 20), cv::Rect(50, 50, 21, 20)}), cv::Rect(50, 50, 21, 20));
}
