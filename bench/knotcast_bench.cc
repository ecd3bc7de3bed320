// Speed of knotcast's hot paths on 720x528 frames, with Google Benchmark:
//
//   build/bin/knotcast_bench [--benchmark_min_time=0.2] [--benchmark_filter=Warp|Remap]
//
// - BM_Remap/WxH: a bare cv::remap (bilinear, BGR, one thread) of the frame
//   through the mesh's displacement, precomputed: the floor for any backward
//   warp. BM_RemapFixedMaps/WxH: the same with OpenCV's fixed-point maps.
// - BM_MeshWarp/WxH: the decoder's piecewise-affine warp of a call's picture
//   (100 knots, the face's moving, the background's still);
//   BM_MeshWarpAllMoving/WxH: every knot moving.
// - BM_KnotSearchError/WxH: the error of each tracked knot's triangles
//   against the next frame, as the encoder's knot search measures it;
//   BM_KnotSearchErrorMemoNew / Remembered/WxH: the same through the
//   search's memo, empty at the start of the pass / holding every triangle.
// - BM_TpsWarp/WxH: the thin-plate-spline warp of the same picture, the
//   spline's fit and field included.
// - BM_RbfFit/N: an exact thin-plate-spline fit through N 2-D examples.
// - BM_TrackerTrack: knotcast::Tracker on consecutive real frames.
// - BM_EncodeMotion / BM_DecodeMotion: the knot motion coder, 48 knots.
// - BM_DecodeParams / BM_DecodeKeyframe: Decoder::Decode of real packets made
//   by Encoder + Tracker from the clip.
//
// Every benchmark counts frames as items, so items_per_second is frames per second.
// The pictures are Megamind.avi from Debian's opencv-doc (from frame 100); a
// synthetic textured picture moving slowly stands in when the file is absent.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "datagram_feed.h"
#include "knot_coding.h"
#include "knotcast.pb.h"
#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "knotcast/encoder.h"
#include "knotcast/image.h"
#include "knotcast/net.h"
#include "knotcast/rbf.h"
#include "knotcast/tracker.h"
#include "mesh.h"
#include "receiver_state.h"
#include "warp.h"

namespace knotcast {
namespace {

constexpr int kWidth = 720;
constexpr int kHeight = 528;
constexpr int kFirstFrame = 100;     // frame 100 of the clip: a face, not a title card
constexpr int kClipFrames = 48;      // frames kept in memory for the tracker and the encoder
constexpr int kInteriorKnots = 48;   // the tracker's default
constexpr int kBorderPerEdge = 4;    // the encoder's default

const char* ClipPath() {
  const char* env = std::getenv("KNOTCAST_BENCH_CLIP");
  return env && *env ? env : "/usr/share/doc/opencv-doc/examples/data/Megamind.avi";
}

FrameView ViewOf(const cv::Mat& m) {
  return FrameView{m.data, m.cols, m.rows, static_cast<std::ptrdiff_t>(m.step[0])};
}

Image ImageOf(const cv::Mat& m) {
  Image img(m.cols, m.rows);
  for (int y = 0; y < m.rows; ++y) std::copy_n(m.ptr<uint8_t>(y), size_t(m.cols) * 3, img.row(y));
  return img;
}

// A stand-in for the clip: smooth blobs plus fine texture, drifting a little
// each frame so that the tracker has corners to follow.
cv::Mat SyntheticFrame(int t) {
  cv::Mat big(kHeight + 64, kWidth + 64, CV_8UC3);
  cv::RNG rng(12345);
  rng.fill(big, cv::RNG::UNIFORM, cv::Scalar::all(0), cv::Scalar::all(255));
  cv::GaussianBlur(big, big, cv::Size(0, 0), 3.0);
  for (int i = 0; i < 40; ++i) {
    const cv::Point c(rng.uniform(0, big.cols), rng.uniform(0, big.rows));
    cv::circle(big, c, rng.uniform(10, 60), cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)),
               cv::FILLED, cv::LINE_AA);
  }
  const int dx = 32 + int(std::lround(8 * std::sin(t * 0.05))), dy = 32 + int(std::lround(6 * std::cos(t * 0.04)));
  return big(cv::Rect(dx, dy, kWidth, kHeight)).clone();
}

struct Clip {
  std::vector<cv::Mat> frames;  // kClipFrames consecutive frames, 720x528 BGR, continuous
  bool real = false;
};

const Clip& GetClip() {
  static const Clip clip = [] {
    Clip c;
    cv::VideoCapture cap(ClipPath());
    if (cap.isOpened()) {
      cap.set(cv::CAP_PROP_POS_FRAMES, kFirstFrame);
      cv::Mat f;
      while (int(c.frames.size()) < kClipFrames && cap.read(f)) {
        if (f.cols != kWidth || f.rows != kHeight) cv::resize(f, f, cv::Size(kWidth, kHeight), 0, 0, cv::INTER_AREA);
        c.frames.push_back(f.clone());
      }
    }
    c.real = int(c.frames.size()) == kClipFrames;
    if (!c.real) {
      std::fprintf(stderr, "knotcast_bench: %s not readable; using a synthetic picture\n", ClipPath());
      c.frames.clear();
      for (int t = 0; t < kClipFrames; ++t) c.frames.push_back(SyntheticFrame(t));
    }
    return c;
  }();
  return clip;
}

// ---------------------------------------------------------------------------
// The warp and its floor.

// A call's picture at any size: the clip's frame scaled to width x height,
// the border knots, and 100 tracked knots, 60 on the face (the middle of
// the frame) and 40 on the background. With `all_moving` every tracked
// knot moves; otherwise only the face ones do, as in a call where the
// background stands still.
struct WarpScene {
  int width = 0, height = 0;
  Image src;
  std::vector<IntPoint> src_units;  // 1/8 pixel, corners first
  std::vector<Knot> src_knots, dst_knots;
  std::vector<Triangle> mesh;
  cv::Mat map;  // CV_32FC2: for each destination pixel, where WarpMesh samples the source
  cv::Mat fixed_map, fixed_frac;  // the same map converted to OpenCV's fixed-point form
};

constexpr int kSceneFaceKnots = 60, kSceneBackgroundKnots = 40;

// A smooth displacement of a few pixels (at 720 wide), like a head turning a little.
Knot Displacement(float x, float y, int w, int h) {
  const double u = x / w, v = y / h, a = w / 720.0;
  return Knot{float(a * (3.0 * std::sin(2 * M_PI * (u + 0.3 * v)) + 1.5 * std::cos(2 * M_PI * 2 * v))),
              float(a * (2.5 * std::cos(2 * M_PI * (v - 0.2 * u)) + 1.0 * std::sin(2 * M_PI * 3 * u)))};
}

// The exact backward map of the piecewise-affine warp, triangle by triangle.
cv::Mat BackwardMap(const WarpScene& s) {
  cv::Mat map(s.height, s.width, CV_32FC2);
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) map.at<cv::Vec2f>(y, x) = cv::Vec2f(float(x), float(y));
  for (const Triangle& t : s.mesh) {
    const Knot& d0 = s.dst_knots[t.a];
    const Knot& d1 = s.dst_knots[t.b];
    const Knot& d2 = s.dst_knots[t.c];
    const Knot& s0 = s.src_knots[t.a];
    const Knot& s1 = s.src_knots[t.b];
    const Knot& s2 = s.src_knots[t.c];
    const double det = (double(d1.x) - d0.x) * (double(d2.y) - d0.y) - (double(d2.x) - d0.x) * (double(d1.y) - d0.y);
    if (std::abs(det) < 1e-9) continue;
    const int x0 = std::max(0, int(std::floor(std::min({d0.x, d1.x, d2.x}))));
    const int x1 = std::min(s.width - 1, int(std::ceil(std::max({d0.x, d1.x, d2.x}))));
    const int y0 = std::max(0, int(std::floor(std::min({d0.y, d1.y, d2.y}))));
    const int y1 = std::min(s.height - 1, int(std::ceil(std::max({d0.y, d1.y, d2.y}))));
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        // Barycentric coordinates of (x, y) in the destination triangle.
        const double l1 = ((x - d0.x) * (double(d2.y) - d0.y) - (double(d2.x) - d0.x) * (y - d0.y)) / det;
        const double l2 = ((double(d1.x) - d0.x) * (y - d0.y) - (x - d0.x) * (double(d1.y) - d0.y)) / det;
        const double l0 = 1 - l1 - l2;
        if (l0 < -1e-9 || l1 < -1e-9 || l2 < -1e-9) continue;
        map.at<cv::Vec2f>(y, x) = cv::Vec2f(float(l0 * s0.x + l1 * s1.x + l2 * s2.x),
                                             float(l0 * s0.y + l1 * s1.y + l2 * s2.y));
      }
    }
  }
  return map;
}

WarpScene MakeWarpScene(int w, int h, bool all_moving) {
  WarpScene s;
  s.width = w, s.height = h;
  cv::Mat frame;
  cv::resize(GetClip().frames[0], frame, cv::Size(w, h), 0, 0, cv::INTER_LINEAR);
  s.src = ImageOf(frame);
  // Corners first, then the rest of the border, as the codec lays them out.
  s.src_units = BorderKnots(w, h, kBorderPerEdge);
  const size_t border = s.src_units.size();
  std::mt19937 rng(2024);
  const int32_t margin = 24 * kSubpixel;
  std::uniform_int_distribution<int32_t> ux(margin, (w - 1) * kSubpixel - margin);
  std::uniform_int_distribution<int32_t> uy(margin, (h - 1) * kSubpixel - margin);
  // The face: an ellipse in the middle third of the frame.
  auto on_face = [&](const IntPoint& p) {
    const double dx = (p.x / double(kSubpixel) - w / 2.0) / (w / 6.0), dy = (p.y / double(kSubpixel) - h / 2.0) / (h / 3.0);
    return dx * dx + dy * dy <= 1.0;
  };
  std::vector<bool> moving(border, false);
  int face = 0, background = 0;
  while (face < kSceneFaceKnots || background < kSceneBackgroundKnots) {
    const IntPoint p{ux(rng), uy(rng)};
    const bool f = on_face(p);
    if (f ? face >= kSceneFaceKnots : background >= kSceneBackgroundKnots) continue;
    (f ? face : background)++;
    s.src_units.push_back(p);
    moving.push_back(f || all_moving);
  }
  s.mesh = Triangulate(s.src_units);
  for (size_t i = 0; i < s.src_units.size(); ++i) {
    const IntPoint p = s.src_units[i];
    const Knot k{p.x / float(kSubpixel), p.y / float(kSubpixel)};
    s.src_knots.push_back(k);
    if (!moving[i]) {
      s.dst_knots.push_back(k);
    } else {
      // The receiver's knots are 1/8-pixel integers too.
      const Knot d = Displacement(k.x, k.y, w, h);
      const int32_t qx = p.x + int32_t(std::lround(d.x * kSubpixel));
      const int32_t qy = p.y + int32_t(std::lround(d.y * kSubpixel));
      s.dst_knots.push_back(Knot{qx / float(kSubpixel), qy / float(kSubpixel)});
    }
  }
  s.map = BackwardMap(s);
  cv::convertMaps(s.map, cv::noArray(), s.fixed_map, s.fixed_frac, CV_16SC2);
  // A triangulation of n points, h of them on the hull, has 2n - 2 - h
  // triangles; fewer means Triangulate() dropped points and the warp below
  // is not the decoder's real workload.
  const size_t expected = 2 * s.src_units.size() - 2 - border;
  if (s.mesh.size() != expected)
    std::fprintf(stderr, "knotcast_bench: warning: Triangulate() gave %zu triangles for %zu knots, expected %zu\n",
                 s.mesh.size(), s.src_units.size(), expected);
  return s;
}

const WarpScene& GetWarpScene(int w, int h, bool all_moving = false) {
  static std::map<std::tuple<int, int, bool>, std::unique_ptr<WarpScene>> scenes;
  auto& slot = scenes[{w, h, all_moving}];
  if (!slot) slot = std::make_unique<WarpScene>(MakeWarpScene(w, h, all_moving));
  return *slot;
}

double MeanAbsDiff(const Image& a, const cv::Mat& b) {
  double sum = 0;
  for (int y = 0; y < a.height; ++y) {
    const uint8_t* pa = a.row(y);
    const uint8_t* pb = b.ptr<uint8_t>(y);
    for (int i = 0; i < a.width * 3; ++i) sum += std::abs(int(pa[i]) - int(pb[i]));
  }
  return sum / (double(a.width) * a.height * 3);
}

// Every warp benchmark runs single-threaded, like the codec (OpenCV's own
// threads are switched off for the remaps).
class OneOpenCvThread {
 public:
  OneOpenCvThread() : saved_(cv::getNumThreads()) { cv::setNumThreads(1); }
  ~OneOpenCvThread() { cv::setNumThreads(saved_); }

 private:
  int saved_;
};

// The decoder's piecewise-affine warp of a whole view.
void BM_MeshWarp(benchmark::State& state, int w, int h, bool all_moving) {
  const WarpScene& s = GetWarpScene(w, h, all_moving);
  Image dst(w, h);
  for (auto _ : state) {
    WarpMesh(s.src, s.src_knots, s.dst_knots, s.mesh, &dst);
    benchmark::DoNotOptimize(dst.pixels.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["knots"] = double(s.src_knots.size());
  state.counters["triangles"] = double(s.mesh.size());
  // The two warps must draw the same picture, or the comparison means nothing.
  cv::Mat ref;
  cv::Mat src_mat(h, w, CV_8UC3, const_cast<uint8_t*>(s.src.pixels.data()));
  cv::remap(src_mat, ref, s.map, cv::noArray(), cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  state.counters["mad_vs_remap"] = MeanAbsDiff(dst, ref);
}

// What the encoder's knot search measures for each candidate position of a
// knot (here a pixel to the right of the scene's): the error of its
// triangles against the frame, sampled on the grid
// it uses at this size (every min(w, h) / 100-th pixel). One item is one
// tracked knot's measurement.
// The knot search's set-up for the scene of w x h: the next frame as its
// target, the grid it samples at that size, each knot's triangles and
// their places in the mesh, and how many border knots come first.
struct KnotSearchCase {
  const WarpScene& s;
  cv::Mat next;
  FrameView target;
  int grid;
  std::vector<std::vector<Triangle>> incident;
  std::vector<std::vector<uint32_t>> ids;
  size_t border;
  KnotSearchCase(int w, int h)
      : s(GetWarpScene(w, h)),
        grid(std::max(1, std::min(w, h) / 100)),
        incident(s.src_knots.size()),
        ids(s.src_knots.size()),
        border(BorderKnots(w, h, kBorderPerEdge).size()) {
    cv::resize(GetClip().frames[1], next, cv::Size(w, h), 0, 0, cv::INTER_LINEAR);
    target = ViewOf(next);
    for (size_t id = 0; id < s.mesh.size(); ++id)
      for (uint16_t v : {s.mesh[id].a, s.mesh[id].b, s.mesh[id].c})
        incident[v].push_back(s.mesh[id]), ids[v].push_back(uint32_t(id));
  }
};

void BM_KnotSearchError(benchmark::State& state, int w, int h) {
  const KnotSearchCase c(w, h);
  const WarpScene& s = c.s;
  const auto& incident = c.incident;
  const FrameView& target = c.target;
  const int grid = c.grid;
  const size_t border = c.border;
  // Each knot a pixel to the right of where the scene has it: a candidate,
  // so that all its triangles are sampled, none copied.
  std::vector<Knot> moved = s.dst_knots;
  uint64_t sum = 0, samples = 0;
  for (auto _ : state) {
    for (size_t k = border; k < s.src_knots.size(); ++k) {
      moved[k].x += 1.0f;
      const WarpError e = MeasureWarpError(s.src, s.src_knots, moved, incident[k], target, grid);
      moved[k].x -= 1.0f;
      sum += e.sum, samples += e.samples;
    }
    benchmark::DoNotOptimize(sum);
  }
  state.SetItemsProcessed(state.iterations() * int64_t(s.src_knots.size() - border));
  state.counters["samples_per_knot"] = double(samples) / 3.0 / double(state.iterations()) /
                                       double(s.src_knots.size() - border);
  state.counters["mean_error"] = samples ? double(sum) / double(samples) : 0.0;
}

// The same measurements through the knot search's memo (MeshErrorMemo): with
// `remembered`, every triangle was measured at these corners before (a knot
// visited again whose neighbours did not move); else the memo starts empty
// each pass, so each triangle is measured for the first of its three knots
// and found for the other two. One item is one tracked knot's measurement.
void BM_KnotSearchErrorMemo(benchmark::State& state, int w, int h, bool remembered) {
  const KnotSearchCase c(w, h);
  const WarpScene& s = c.s;
  const FrameView& target = c.target;
  const int grid = c.grid;
  const size_t border = c.border;
  std::vector<Knot> moved = s.dst_knots;
  for (size_t k = border; k < moved.size(); ++k) moved[k].x += 1.0f;  // all candidates: none copied
  MeshErrorMemo memo;
  memo.Reset(s.mesh.size());
  auto pass = [&] {
    uint64_t sum = 0;
    for (size_t k = border; k < s.src_knots.size(); ++k)
      sum += memo.Measure(s.src, s.src_knots, moved, s.mesh, c.ids[k], target, grid).sum;
    return sum;
  };
  if (remembered) pass();
  for (auto _ : state) {
    if (!remembered) memo.Reset(s.mesh.size());
    benchmark::DoNotOptimize(pass());
  }
  state.SetItemsProcessed(state.iterations() * int64_t(s.src_knots.size() - border));
}

// The thin-plate-spline warp of the same view through the same knots,
// everything included: the spline's fit, its field on the lattice, the warp.
void BM_TpsWarp(benchmark::State& state, int w, int h) {
  const WarpScene& s = GetWarpScene(w, h);
  Image dst(w, h);
  bool ok = true;
  for (auto _ : state) {
    ok &= WarpTps(s.src, s.src_knots, s.dst_knots, &dst);
    benchmark::DoNotOptimize(dst.pixels.data());
    benchmark::ClobberMemory();
  }
  if (!ok) state.SkipWithError("WarpTps found no spline");
  state.SetItemsProcessed(state.iterations());
  state.counters["knots"] = double(s.src_knots.size());
}

// The floor for any backward warp: a bare cv::remap (bilinear, BGR) of the
// frame through the mesh's displacement, precomputed. BM_Remap takes the
// float map, as most callers do; BM_RemapFixedMaps OpenCV's own fixed-point
// maps, converted once in advance (its fastest path).
void BM_Remap(benchmark::State& state, int w, int h, bool fixed_maps) {
  const WarpScene& s = GetWarpScene(w, h);
  const cv::Mat src(h, w, CV_8UC3, const_cast<uint8_t*>(s.src.pixels.data()));
  cv::Mat dst(h, w, CV_8UC3);
  OneOpenCvThread one;
  for (auto _ : state) {
    if (fixed_maps) {
      cv::remap(src, dst, s.fixed_map, s.fixed_frac, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
    } else {
      cv::remap(src, dst, s.map, cv::noArray(), cv::INTER_LINEAR, cv::BORDER_REPLICATE);
    }
    benchmark::DoNotOptimize(dst.data);
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations());
}

const bool kWarpBenchmarksRegistered = [] {
  const std::pair<int, int> sizes[] = {{720, 528}, {1280, 720}};
  for (auto [w, h] : sizes) {
    const std::string size = std::to_string(w) + "x" + std::to_string(h);
    benchmark::RegisterBenchmark(("BM_Remap/" + size).c_str(), BM_Remap, w, h, false)->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_RemapFixedMaps/" + size).c_str(), BM_Remap, w, h, true)
        ->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_MeshWarp/" + size).c_str(), BM_MeshWarp, w, h, false)
        ->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_MeshWarpAllMoving/" + size).c_str(), BM_MeshWarp, w, h, true)
        ->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_TpsWarp/" + size).c_str(), BM_TpsWarp, w, h)->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_KnotSearchError/" + size).c_str(), BM_KnotSearchError, w, h)
        ->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_KnotSearchErrorMemoNew/" + size).c_str(), BM_KnotSearchErrorMemo, w, h, false)
        ->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("BM_KnotSearchErrorMemoRemembered/" + size).c_str(), BM_KnotSearchErrorMemo, w, h,
                                 true)
        ->Unit(benchmark::kMicrosecond);
  }
  return true;
}();

// ---------------------------------------------------------------------------
// The RBF module: a thin-plate spline with its linear term through N
// scattered 2-D examples with 2 outputs (a warp's knots), solved exactly.

void BM_RbfFit(benchmark::State& state) {
  const int n = int(state.range(0));
  RbfSamples samples;
  samples.dims = 2, samples.outputs = 2;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0, 1280), d(-3, 3);
  for (int i = 0; i < n; ++i) {
    samples.x.push_back(u(rng)), samples.x.push_back(u(rng) * 0.5625);
    samples.y.push_back(d(rng)), samples.y.push_back(d(rng));
  }
  bool ok = true;
  for (auto _ : state) {
    auto model = RbfModel::Fit(samples, RbfSettings{});
    ok &= model.ok();
    benchmark::DoNotOptimize(model);
  }
  if (!ok) state.SkipWithError("RbfModel::Fit failed");
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_RbfFit)->Arg(100)->Arg(1000)->Unit(benchmark::kMicrosecond);

// ---------------------------------------------------------------------------
// The tracker.

void BM_TrackerTrack(benchmark::State& state) {
  const Clip& clip = GetClip();
  TrackerConfig config;
  config.detect_face = false;
  auto tracker = Tracker::Create(config);
  if (!tracker.ok()) {
    state.SkipWithError(tracker.status().message().c_str());
    return;
  }
  Tracker& t = *tracker.value();
  // The first call seeds; time only the frame-to-frame tracking after it.
  if (auto seeded = t.Track(ViewOf(clip.frames[0])); !seeded.ok()) {
    state.SkipWithError(seeded.status().message().c_str());
    return;
  }
  // Walk the clip forth and back, so every call sees the next real frame.
  const int n = int(clip.frames.size());
  int i = 0, dir = 1;
  size_t knots = 0;
  uint32_t first_generation = 0, generation = 0;
  bool have_generation = false;
  for (auto _ : state) {
    if (i + dir < 0 || i + dir >= n) dir = -dir;
    i += dir;
    auto set = t.Track(ViewOf(clip.frames[i]));
    if (!set.ok()) {
      state.SkipWithError(set.status().message().c_str());
      return;
    }
    knots = set->knots.size();
    generation = set->generation;
    if (!have_generation) first_generation = generation, have_generation = true;
    benchmark::DoNotOptimize(set->knots.data());
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["knots"] = double(knots);
  state.counters["reseeds"] = double(generation - first_generation);
}
BENCHMARK(BM_TrackerTrack)->Unit(benchmark::kMillisecond);

// ---------------------------------------------------------------------------
// The knot motion coder.

std::vector<Motion> RandomMotions(size_t count) {
  std::mt19937 rng(7);
  // Mostly still knots, some one step, a few two or three: a talking head.
  std::discrete_distribution<int> magnitude({60, 25, 10, 5});
  std::bernoulli_distribution negative(0.5);
  std::vector<Motion> out(count);
  for (size_t f = 0; f < count; ++f) {
    out[f].sequence = uint32_t(f) & ((1u << kSequenceBits) - 1);
    out[f].steps.resize(kInteriorKnots);
    for (IntPoint& s : out[f].steps) {
      s.x = magnitude(rng) * (negative(rng) ? -1 : 1);
      s.y = magnitude(rng) * (negative(rng) ? -1 : 1);
    }
  }
  return out;
}

void BM_EncodeMotion(benchmark::State& state) {
  const std::vector<Motion> motions = RandomMotions(64);
  size_t i = 0, bytes = 0;
  for (auto _ : state) {
    std::vector<uint8_t> packet = EncodeMotion(motions[i]);
    bytes += packet.size();
    benchmark::DoNotOptimize(packet.data());
    i = (i + 1) % motions.size();
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["bits_per_frame"] = state.iterations() ? 8.0 * bytes / state.iterations() : 0;
}
BENCHMARK(BM_EncodeMotion);

void BM_DecodeMotion(benchmark::State& state) {
  const std::vector<Motion> motions = RandomMotions(64);
  std::vector<std::vector<uint8_t>> packets;
  for (const Motion& m : motions) packets.push_back(EncodeMotion(m));
  // Check the round trip once, outside the timed loop.
  for (size_t k = 0; k < packets.size(); ++k) {
    auto back = DecodeMotion(packets[k].data(), packets[k].size(), kInteriorKnots);
    bool same = back.ok() && back->sequence == motions[k].sequence;
    for (size_t j = 0; same && j < motions[k].steps.size(); ++j)
      same = back->steps[j].x == motions[k].steps[j].x && back->steps[j].y == motions[k].steps[j].y;
    if (!same) {
      state.SkipWithError("DecodeMotion does not give back what EncodeMotion coded");
      return;
    }
  }
  size_t i = 0;
  for (auto _ : state) {
    auto motion = DecodeMotion(packets[i].data(), packets[i].size(), kInteriorKnots);
    benchmark::DoNotOptimize(motion);
    i = (i + 1) % packets.size();
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_DecodeMotion);

// ---------------------------------------------------------------------------
// The decoder, on packets the real encoder made.

struct EncodedClip {
  StreamInfo stream;
  std::vector<uint8_t> keyframe;              // the first packet
  std::vector<std::vector<uint8_t>> params;   // the parameter packets that follow it, up to the next keyframe
  std::string error;                          // why there are none
};

const EncodedClip& GetEncodedClip() {
  static const EncodedClip encoded = [] {
    EncodedClip e;
    const Clip& clip = GetClip();
    e.stream.width = kWidth;
    e.stream.height = kHeight;
    e.stream.fps_num = 2997;
    e.stream.fps_den = 125;
    TrackerConfig tc;
    tc.detect_face = false;
    auto tracker = Tracker::Create(tc);
    if (!tracker.ok()) {
      e.error = "Tracker::Create: " + tracker.status().message();
      return e;
    }
    EncoderConfig ec;
    ec.stream = e.stream;
    ec.packet_interval = 1;  // a motion packet every frame: the decoder's heaviest case
    auto encoder = Encoder::Create(ec, tracker->get());
    if (!encoder.ok()) {
      e.error = "Encoder::Create: " + encoder.status().message();
      return e;
    }
    bool ended = false;
    for (size_t i = 0; i < clip.frames.size() && !ended; ++i) {
      auto records = encoder.value()->Encode(ViewOf(clip.frames[i]));
      if (!records.ok()) {
        e.error = "Encoder::Encode: " + records.status().message();
        return e;
      }
      for (EncodedFrame& frame : records.value()) {
        if (e.keyframe.empty()) {
          e.keyframe = std::move(frame.packet);
        } else if (frame.keyframe != KeyframeReason::kNone) {
          ended = true;
          break;
        } else if (!frame.packet.empty()) {
          e.params.push_back(std::move(frame.packet));
        }
      }
    }
    if (e.params.empty()) e.error = "the encoder made no parameter packets after its first keyframe";
    return e;
  }();
  return encoded;
}

// The encoded clip, or null with the benchmark skipped for the reason it could not be made.
const EncodedClip* EncodedClipOrSkip(benchmark::State& state) {
  const EncodedClip& e = GetEncodedClip();
  if (e.error.empty()) return &e;
  state.SkipWithError(e.error.c_str());
  return nullptr;
}

std::unique_ptr<Decoder> DecoderAfterKeyframe(const EncodedClip& e, std::string* error) {
  auto decoder = Decoder::Create(e.stream);
  if (!decoder.ok()) {
    *error = "Decoder::Create: " + decoder.status().message();
    return nullptr;
  }
  if (Status st = decoder.value()->Decode(e.keyframe.data(), e.keyframe.size()); !st.ok()) {
    *error = "keyframe: " + st.message();
    return nullptr;
  }
  return std::move(decoder.value());
}

void BM_DecodeParams(benchmark::State& state) {
  const EncodedClip* clip = EncodedClipOrSkip(state);
  if (!clip) return;
  const EncodedClip& e = *clip;
  std::string error;
  std::unique_ptr<Decoder> decoder = DecoderAfterKeyframe(e, &error);
  if (!decoder) {
    state.SkipWithError(error.c_str());
    return;
  }
  // Parameter packets carry motion, so they are decoded in stream order; at
  // the end of the run the decoder starts again from the keyframe, untimed.
  size_t i = 0, bytes = 0;
  for (auto _ : state) {
    if (i == e.params.size()) {
      state.PauseTiming();
      decoder = DecoderAfterKeyframe(e, &error);
      i = 0;
      state.ResumeTiming();
      if (!decoder) {
        state.SkipWithError(error.c_str());
        return;
      }
    }
    const std::vector<uint8_t>& p = e.params[i++];
    if (Status st = decoder->Decode(p.data(), p.size()); !st.ok()) {
      state.SkipWithError(("parameter packet: " + st.message()).c_str());
      return;
    }
    bytes += p.size();
    benchmark::DoNotOptimize(decoder->picture().pixels.data());
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["packets"] = double(e.params.size());
  state.counters["packet_bytes"] = state.iterations() ? double(bytes) / state.iterations() : 0;
}
BENCHMARK(BM_DecodeParams)->Unit(benchmark::kMicrosecond);

void BM_DecodeKeyframe(benchmark::State& state) {
  const EncodedClip* clip = EncodedClipOrSkip(state);
  if (!clip) return;
  const EncodedClip& e = *clip;
  auto decoder = Decoder::Create(e.stream);
  if (!decoder.ok()) {
    state.SkipWithError(decoder.status().message().c_str());
    return;
  }
  for (auto _ : state) {
    if (Status st = decoder.value()->Decode(e.keyframe.data(), e.keyframe.size()); !st.ok()) {
      state.SkipWithError(("keyframe: " + st.message()).c_str());
      return;
    }
    benchmark::DoNotOptimize(decoder.value()->picture().pixels.data());
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["packet_bytes"] = double(e.keyframe.size());
}
BENCHMARK(BM_DecodeKeyframe)->Unit(benchmark::kMillisecond);

// What a forged datagram costs a receiver without a key (with one it does
// not open): 65 media fragments, each telling of max_frames_ahead empty
// frames before a frame at the edge of the window, the most marking one
// datagram may ask for. The receiver has taken frame 0 and waits for frame
// 1's second fragment, so nothing goes out and the window stays put.
// (Found in review: 0.64 ms a datagram, 0.25 ms with the marking capped per
// datagram, 0.02-0.03 ms with the window a ring instead of a map.)
void BM_ReceiverForgedEmptyMarks(benchmark::State& state) {
  const EncodedClip* clip = EncodedClipOrSkip(state);
  if (!clip) return;
  const EncodedClip& e = *clip;
  net::ReceiverConfig rc;
  rc.reorder_wait_s = rc.fragment_wait_s = 10;  // frame 1 is waited for through the run
  auto feed = net::DatagramFeed::Create(rc);
  if (!feed.ok()) {
    state.SkipWithError(feed.status().message().c_str());
    return;
  }
  uint64_t frames = 0;
  const auto sink = [&](const StreamInfo&, const net::ReceivedFrame&) { return ++frames, Status::Ok(); };
  constexpr uint16_t kFrom = 9;  // nothing listens there: the NACKs go nowhere
  uint32_t seq = 0;
  auto send = [&](const wire::Datagram& d) {
    const std::string b = d.SerializeAsString();
    return feed.value()->Feed(reinterpret_cast<const uint8_t*>(b.data()), b.size(), kFrom, sink, false);
  };
  wire::Datagram first;
  first.set_net_version(net::kNetVersion);
  first.set_stream_id(7);
  {
    StreamInfo live = e.stream;
    live.frame_count = 0;
    const std::vector<uint8_t> header = EncodeStreamHeader(live);
    wire::MediaFragment* m = first.mutable_media();
    m->set_seq(seq++), m->set_frame(0), m->set_fragments(1);
    m->set_data(std::string(e.params[0].begin(), e.params[0].end()));  // any record: it need not decode
    m->set_stream_header(std::string(header.begin(), header.end()));
  }
  wire::Datagram half;
  half.set_net_version(net::kNetVersion);
  half.set_stream_id(7);
  half.mutable_media()->set_seq(seq++), half.mutable_media()->set_frame(1);
  half.mutable_media()->set_fragments(2), half.mutable_media()->set_data("xx");
  seq++;  // fragment 1 of frame 1 never comes
  if (!send(first).ok() || !send(half).ok() || frames != 1) {
    state.SkipWithError("the receiver did not take the stream");
    return;
  }
  const uint32_t edge = 1 + rc.max_frames_ahead;
  size_t bytes = 0;
  for (auto _ : state) {
    wire::Datagram d;
    d.set_net_version(net::kNetVersion);
    d.set_stream_id(7);
    auto fill = [&](wire::MediaFragment* f) {
      f->set_seq(seq++), f->set_frame(edge), f->set_fragments(0);
      f->set_empty_before(rc.max_frames_ahead), f->set_empty_after(rc.max_frames_ahead);
    };
    fill(d.mutable_media());
    for (int i = 0; i < 64; ++i) fill(d.add_more_media());
    state.PauseTiming();
    const std::string b = d.SerializeAsString();
    state.ResumeTiming();
    if (Status st = feed.value()->Feed(reinterpret_cast<const uint8_t*>(b.data()), b.size(), kFrom, sink, false);
        !st.ok()) {
      state.SkipWithError(st.message().c_str());
      return;
    }
    bytes = b.size();
  }
  if (frames != 1) state.SkipWithError("frames went out: the window moved during the run");
  state.SetItemsProcessed(state.iterations());
  state.counters["datagram_bytes"] = double(bytes);
}
BENCHMARK(BM_ReceiverForgedEmptyMarks)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace knotcast

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  const knotcast::Clip& clip = knotcast::GetClip();
  benchmark::AddCustomContext("knotcast.picture", clip.real ? std::string(knotcast::ClipPath()) + " from frame 100"
                                                            : std::string("synthetic texture"));
  benchmark::AddCustomContext("knotcast.size", "720x528");
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
