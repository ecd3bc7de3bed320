#include "animate_command.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "animation_suite.h"
#include "avatar.h"
#include "command_line.h"
#include "knotcast/animation.h"
#include "knotcast/face_match.h"
#include "knotcast/tracker.h"
#include "pipeline.h"
#include "video_io.h"
#include "wire_models.h"

namespace knotcast::demo {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kPi = 3.14159265358979323846;
constexpr std::uintmax_t kMaxJsonBytes = 64u << 20;

const char* kAnimateHelp =
    "usage: knotcast animate keys INPUT -o KEYS.json [--every N] [--frames N] [--knots N] [--no-face] [--grid N]\n"
    "       knotcast animate inbetween --keys KEYS.json -o OUT [--fps N] [--kernel K] [--shape E] [--warp mesh|tps]\n"
    "       knotcast animate learn --examples EX.json -o SHEET.png [--grid N] [--video OUT] [--path-frames N]\n"
    "                              [--kernel K] [--network rbf|hyperbf] [--shape E]\n"
    "       knotcast animate head-examples -o EX.json\n"
    "       knotcast animate retarget --prototype VIDEO --target IMAGE -o OUT [--target-knots JSON]\n"
    "                              [--prototype-knots JSON] [--mode scaled|parallel] [--smooth L] [--frames N]\n"
    "                              [--side-by-side]\n"
    "Animation from examples: knots are learned from a few examples, pictures are the examples warped to them.\n"
    "keys: tracks INPUT and writes every N-th frame (default 4) as a key: KEYS.json and a PNG per key\n"
    "  beside it (KEYS-0000.png, ...). The knots are never reseeded, so every key has the same ones.\n"
    "  --grid N: N x N knots on a grid, each moved by dense optical flow (DIS) from frame to frame,\n"
    "  instead of the tracker's --knots corners: small moving figures get knots of their own.\n"
    "inbetween: the frames between the keys of KEYS.json at --fps (default: the file's fps, else 25):\n"
    "  knots by an RBF in time (--kernel, default cubic: the natural cubic spline), pictures by warping\n"
    "  the two keys around each time to those knots and cross-fading them.\n"
    "  KEYS.json: {\"fps\": 25, \"keys\": [{\"time\": 0.0, \"image\": \"a.png\", \"knots\": [[x, y], ...]}, ...]}\n"
    "  (times in seconds; image paths relative to the file; every key has the same knots, in order).\n"
    "learn: knots as a function of a parameter vector (HyperBF or RBF network) from EX.json's examples;\n"
    "  writes a contact sheet of a --grid x --grid (default 5) over the examples' range (the first two\n"
    "  parameters; examples framed) and, with --video, a loop through the parameter space.\n"
    "  EX.json: {\"width\": W, \"height\": H, \"edges\": [[a, b], ...], \"examples\": [{\"params\": [p, ...],\n"
    "  \"knots\": [[x, y], ...], \"image\": \"optional.png\"}, ...]}: drawn as wire frames along the edges, or\n"
    "  the nearest example's image warped to the knots when images are given.\n"
    "head-examples: the synthetic wire-frame head's five examples (rotation 0-60 degrees x expression\n"
    "  0-1, the corners and the centre) as EX.json, for learn.\n"
    "retarget: animates the face in IMAGE with the motion of the face in VIDEO by parallel deformation\n"
    "  (the paper's eq. 5), by default modulated by size (footnote 2: the motion scaled by the target's\n"
    "  size over the prototype's, a zoom of the prototype a zoom of the target); --mode parallel adds the\n"
    "  prototype's displacements unscaled, which tears a smaller face apart. The prototype's\n"
    "  knots are tracked from its first frame; the target's are found automatically (faces aligned by\n"
    "  their eyes, then dense optical flow) unless --target-knots gives them, one per prototype knot\n"
    "  ({\"knots\": [[x, y], ...]}; with --prototype-knots the same points on the prototype's first frame).\n"
    "  --smooth L smooths the target's displacements by a thin-plate spline (default 0.1; 0: none), which\n"
    "  keeps tracking noise from turning small triangles over; --side-by-side puts the prototype beside it.\n"
    "  Kernels: gaussian, multiquadric, inverse-multiquadric, thin-plate, cubic.\n";

Status ReadJson(const std::string& path, json* out) {
  std::error_code ec;
  const auto size = fs::file_size(path, ec);
  if (ec || !fs::is_regular_file(path)) return IoError("cannot read " + path);
  if (size > kMaxJsonBytes) return InvalidArgument(path + " is larger than 64 MB");
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  if (!f) return IoError("cannot read " + path);
  *out = json::parse(ss.str(), nullptr, false);
  if (out->is_discarded()) return InvalidArgument(path + " is not valid JSON");
  if (!out->is_object()) return InvalidArgument(path + ": the top level must be an object");
  return Status::Ok();
}

bool FiniteNumber(const json& v, double* d) {
  if (!v.is_number()) return false;
  *d = v.get<double>();
  return std::isfinite(*d);
}

Result<std::vector<Knot>> KnotsFrom(const json& j, const std::string& where) {
  if (!j.is_array()) return InvalidArgument(where + ": knots must be an array of [x, y]");
  if (j.size() > kMaxAnimationKnots)
    return InvalidArgument(where + ": more than " + std::to_string(kMaxAnimationKnots) + " knots");
  std::vector<Knot> k;
  for (const json& p : j) {
    double x, y;
    if (!p.is_array() || p.size() != 2 || !FiniteNumber(p[0], &x) || !FiniteNumber(p[1], &y) || std::abs(x) > 1e6 ||
        std::abs(y) > 1e6)
      return InvalidArgument(where + ": a knot is not a pair of finite numbers");
    k.push_back({float(x), float(y)});
  }
  if (k.empty()) return InvalidArgument(where + ": no knots");
  return k;
}

json KnotsTo(const std::vector<Knot>& knots) {
  json a = json::array();
  for (const Knot& k : knots) a.push_back({std::round(k.x * 100) / 100, std::round(k.y * 100) / 100});
  return a;
}


std::string Relative(const std::string& base_file, const std::string& path) {
  if (path.empty() || path[0] == '/') return path;
  return (fs::path(base_file).parent_path() / path).string();
}


bool SettingsFrom(const Args& a, KnotMapSettings* s, std::string* err) {
  if (a.options.count("--kernel") && !ParseKernel(a.options.at("--kernel"), &s->kernel)) {
    *err = "--kernel must be gaussian, multiquadric, inverse-multiquadric, thin-plate or cubic";
    return false;
  }
  if (!ChoiceOption(a, "--network", {{"rbf", KnotNetwork::kRbf}, {"hyperbf", KnotNetwork::kHyperBf}}, &s->network, err))
    return false;
  return NumberOption(a, "--shape", 1e-3, 1e3, &s->shape, err);
}

// ---------------------------------------------------------------------------

int Keys(const Args& a) {
  if (a.positional.size() != 2 || !a.options.count("-o")) return Fail("animate keys needs INPUT and -o KEYS.json");
  int every = 4, knots = 48, grid = 0;
  size_t frames = 0;
  std::string err;
  if (!NumberOption(a, "--every", 1, 1000, &every, &err) || !NumberOption(a, "--frames", 0, 1e7, &frames, &err) ||
      !NumberOption(a, "--grid", 0, 32, &grid, &err) ||
      !NumberOption(a, "--knots", 4, double(kMaxAnimationKnots), &knots, &err))
    return Fail(err);
  auto source = VideoSource::Open(a.positional[1]);
  if (!source.ok()) return Fail(source.status());
  TrackerConfig tc;
  tc.max_knots = knots;
  tc.detect_face = !a.flags.count("--no-face");
  tc.reseed_fraction = 1.0;  // never replace the set: keys must share their knots
  auto tracker = Tracker::Create(tc);
  if (!tracker.ok()) return Fail(tracker.status());
  const std::string out = a.options.at("-o");
  const std::string stem = (fs::path(out).parent_path() / fs::path(out).stem()).string();
  const double fps = double((*source)->fps_num()) / (*source)->fps_den();
  json j;
  j["fps"] = fps;
  j["width"] = (*source)->width();
  j["height"] = (*source)->height();
  j["source"] = a.positional[1];
  j["keys"] = json::array();
  std::vector<std::string> written;
  auto fail = [&](const Status& s) {
    for (const auto& p : written) std::remove(p.c_str());
    return Fail(s);
  };
  cv::Mat m, grey, prev_grey, flow;
  bool started = false;
  size_t first_key = 0;
  cv::Ptr<cv::DISOpticalFlow> dis;
  std::vector<Knot> grid_knots;
  if (grid > 0) {
    dis = cv::DISOpticalFlow::create(cv::DISOpticalFlow::PRESET_MEDIUM);
    const int w = (*source)->width(), h = (*source)->height();
    for (int j = 0; j < grid; ++j)
      for (int i = 0; i < grid; ++i) grid_knots.push_back({float((i + 0.5) * w / grid), float((j + 0.5) * h / grid)});
  }
  for (size_t f = 0; (frames == 0 || f < size_t(frames)) && (*source)->Read(&m); ++f) {
    const FrameView v{m.data, m.cols, m.rows, std::ptrdiff_t(m.step)};
    Result<KnotSet> ks = KnotSet{};
    if (grid > 0) {
      // Knots on a grid, each moved by the dense optical flow at its place.
      cv::cvtColor(m, grey, cv::COLOR_BGR2GRAY);
      if (!prev_grey.empty()) {
        dis->calc(prev_grey, grey, flow);
        for (Knot& k : grid_knots) {
          const int x = std::clamp(int(std::lround(k.x)), 0, flow.cols - 1), y = std::clamp(int(std::lround(k.y)), 0, flow.rows - 1);
          const cv::Vec2f d = flow.at<cv::Vec2f>(y, x);
          k.x += d[0], k.y += d[1];
        }
      }
      std::swap(prev_grey, grey);
      ks->knots = grid_knots;
    } else {
      // Keys start at the first frame with knots (a black frame has no corners to seed on).
      ks = started ? (*tracker)->Track(v) : (*tracker)->Reseed(v);
    }
    if (!ks.ok()) return fail(ks.status());
    if (!started && ks->knots.empty()) continue;
    if (!started) started = true, first_key = f;
    if ((f - first_key) % size_t(every)) continue;
    char name[32];
    std::snprintf(name, sizeof name, "-%04zu.png", f);
    const std::string png = stem + name;
    const Status st = WritePicture(png, m);
    if (!st.ok()) return fail(st);
    written.push_back(png);
    j["keys"].push_back({{"time", f / fps}, {"frame", f}, {"image", fs::path(png).filename().string()},
                         {"knots", KnotsTo(ks->knots)}});
  }
  if (j["keys"].size() < 2) return fail(InvalidArgument("fewer than two keys: the clip is too short for --every"));
  const Status st = WriteTextFile(out, j.dump(1));
  if (!st.ok()) return fail(st);
  std::printf("%zu keys of %zu knots, every %d frames, in %s\n", j["keys"].size(), j["keys"][0]["knots"].size(), every,
              out.c_str());
  return 0;
}

int Inbetween(const Args& a) {
  if (!a.options.count("--keys") || !a.options.count("-o")) return Fail("animate inbetween needs --keys KEYS.json and -o OUT");
  KnotMapSettings settings;
  std::string err;
  WarpMethod warp = WarpMethod::kMesh;
  if (!SettingsFrom(a, &settings, &err) ||
      !ChoiceOption(a, "--warp", {{"mesh", WarpMethod::kMesh}, {"tps", WarpMethod::kThinPlateSpline}}, &warp, &err))
    return Fail(err);
  const std::string path = a.options.at("--keys");
  json j;
  const Status rs = ReadJson(path, &j);
  if (!rs.ok()) return Fail(rs);
  double fps = 25;
  if (j.contains("fps") && (!FiniteNumber(j["fps"], &fps) || fps < 0.1 || fps > 1000))
    return Fail(path + ": fps must be a number 0.1..1000");
  if (!NumberOption(a, "--fps", 0.1, 1000, &fps, &err)) return Fail(err);
  if (!j.contains("keys") || !j["keys"].is_array() || j["keys"].size() < 2)
    return Fail(path + ": \"keys\" must list at least two keys");
  if (j["keys"].size() > kMaxAnimationExamples) return Fail(path + ": too many keys");
  std::vector<InbetweenKey> keys;
  for (size_t i = 0; i < j["keys"].size(); ++i) {
    const json& k = j["keys"][i];
    const std::string where = path + ": key " + std::to_string(i);
    InbetweenKey key;
    if (!k.is_object() || !k.contains("time") || !FiniteNumber(k["time"], &key.time) || std::abs(key.time) > 1e6)
      return Fail(where + " has no finite time");
    if (!k.contains("image") || !k["image"].is_string()) return Fail(where + " has no image");
    auto im = LoadPicture(Relative(path, k["image"].get<std::string>()));
    if (!im.ok()) return Fail(im.status());
    auto kn = KnotsFrom(k.value("knots", json()), where);
    if (!kn.ok()) return Fail(kn.status());
    key.view = {std::move(im).value(), std::move(kn).value()};
    keys.push_back(std::move(key));
  }
  auto in = Inbetweener::Create(std::move(keys), settings, warp);
  if (!in.ok()) return Fail(path + ": " + in.status().message());
  const double t0 = in->first_time(), t1 = in->last_time();
  const size_t frames = size_t(std::floor((t1 - t0) * fps + 1e-6)) + 1;
  if (frames > 1000000) return Fail("more than a million frames to write");
  const Image& first = in->keys().front().view.image;
  uint32_t num, den;
  RationalFps(fps, &num, &den);
  auto sink = VideoSink::Create(a.options.at("-o"), first.width, first.height, num, den);
  if (!sink.ok()) return Fail(sink.status());
  for (size_t f = 0; f < frames; ++f) {
    auto picture = in->FrameAt(t0 + f / fps);
    if (!picture.ok()) return Fail(picture.status());
    const Status st = (*sink)->Write(AsMat(*picture));
    if (!st.ok()) return Fail(st);
  }
  const Status st = (*sink)->Close();
  if (!st.ok()) return Fail(st);
  std::printf("%zu frames from %zu keys (%.3f..%.3f s) at %.3g fps in %s\n", frames, in->keys().size(), t0, t1, fps,
              a.options.at("-o").c_str());
  return 0;
}

// ---------------------------------------------------------------------------

struct ExampleSet {
  KnotExamples examples;
  std::vector<Image> images;  // empty, or one per example
  WireEdges edges;
  int width = 0, height = 0;
};

Result<ExampleSet> ReadExamples(const std::string& path) {
  json j;
  KNOTCAST_RETURN_IF_ERROR(ReadJson(path, &j));
  ExampleSet set;
  if (!j.contains("examples") || !j["examples"].is_array() || j["examples"].empty())
    return InvalidArgument(path + ": \"examples\" must list the examples");
  if (j["examples"].size() > kMaxAnimationExamples) return InvalidArgument(path + ": too many examples");
  for (size_t i = 0; i < j["examples"].size(); ++i) {
    const json& e = j["examples"][i];
    const std::string where = path + ": example " + std::to_string(i);
    if (!e.is_object() || !e.contains("params") || !e["params"].is_array() || e["params"].empty() ||
        e["params"].size() > size_t(kMaxAnimationParams))
      return InvalidArgument(where + ": params must be 1.." + std::to_string(kMaxAnimationParams) + " numbers");
    if (i == 0) set.examples.dims = int(e["params"].size());
    if (int(e["params"].size()) != set.examples.dims) return InvalidArgument(where + " has another number of params");
    for (const json& p : e["params"]) {
      double v;
      if (!FiniteNumber(p, &v)) return InvalidArgument(where + ": a param is not a finite number");
      set.examples.params.push_back(v);
    }
    auto kn = KnotsFrom(e.value("knots", json()), where);
    if (!kn.ok()) return kn.status();
    set.examples.knots.push_back(std::move(kn).value());
    if (e.contains("image")) {
      if (!e["image"].is_string()) return InvalidArgument(where + ": image must be a path");
      auto im = LoadPicture(Relative(path, e["image"].get<std::string>()));
      if (!im.ok()) return im.status();
      set.images.push_back(std::move(im).value());
    }
  }
  if (!set.images.empty() && set.images.size() != set.examples.count())
    return InvalidArgument(path + ": give an image for every example or for none");
  KNOTCAST_RETURN_IF_ERROR(set.examples.Check());
  if (set.images.empty()) {
    double w = 0, h = 0;
    if (!FiniteNumber(j.value("width", json()), &w) || !FiniteNumber(j.value("height", json()), &h) || w < 16 ||
        h < 16 || w > 4096 || h > 4096)
      return InvalidArgument(path + ": without images, width and height (16..4096) must be given");
    set.width = int(w), set.height = int(h);
    if (!j.contains("edges") || !j["edges"].is_array() || j["edges"].empty())
      return InvalidArgument(path + ": without images, edges must say what to draw");
    const size_t n = set.examples.knots.front().size();
    for (const json& e : j["edges"]) {
      if (!e.is_array() || e.size() != 2 || !e[0].is_number_integer() || !e[1].is_number_integer() ||
          e[0].get<int64_t>() < 0 || e[1].get<int64_t>() < 0 || size_t(e[0].get<int64_t>()) >= n ||
          size_t(e[1].get<int64_t>()) >= n)
        return InvalidArgument(path + ": an edge is not a pair of knot indices below " + std::to_string(n));
      set.edges.push_back({int(e[0].get<int64_t>()), int(e[1].get<int64_t>())});
    }
  } else {
    set.width = set.images[0].width, set.height = set.images[0].height;
    for (const Image& im : set.images)
      if (im.width != set.width || im.height != set.height)
        return InvalidArgument(path + ": the examples' images differ in size");
  }
  return set;
}

// The picture of `knots` at `params`: the wire frame, or the example nearest
// in (normalised) parameters warped to the knots.
Result<Image> Render(const ExampleSet& set, const std::vector<double>& params, const std::vector<double>& spread,
                     const std::vector<Knot>& knots) {
  if (set.images.empty()) return DrawWire(knots, set.edges, set.width, set.height, 2);
  size_t best = 0;
  double best_d = 1e300;
  const int d = set.examples.dims;
  for (size_t i = 0; i < set.examples.count(); ++i) {
    double s = 0;
    for (int k = 0; k < d; ++k) s += std::pow((set.examples.params[i * d + k] - params[k]) / spread[k], 2);
    if (s < best_d) best_d = s, best = i;
  }
  return WarpView({set.images[best], set.examples.knots[best]}, knots, WarpMethod::kMesh);
}

int Learn(const Args& a) {
  if (!a.options.count("--examples") || !a.options.count("-o"))
    return Fail("animate learn needs --examples EX.json and -o SHEET.png");
  KnotMapSettings settings;
  int grid = 5, path_frames = 100;
  std::string err;
  if (!SettingsFrom(a, &settings, &err) || !NumberOption(a, "--grid", 2, 32, &grid, &err) ||
      !NumberOption(a, "--path-frames", 2, 100000, &path_frames, &err))
    return Fail(err);
  auto set = ReadExamples(a.options.at("--examples"));
  if (!set.ok()) return Fail(set.status());
  auto map = KnotMap::Learn(set->examples, settings);
  if (!map.ok()) return Fail(map.status());
  const int d = set->examples.dims;
  std::vector<double> lo(d, 1e300), hi(d, -1e300), mean(d, 0), spread(d, 1);
  for (size_t i = 0; i < set->examples.count(); ++i)
    for (int k = 0; k < d; ++k) {
      const double v = set->examples.params[i * d + k];
      lo[k] = std::min(lo[k], v), hi[k] = std::max(hi[k], v), mean[k] += v / set->examples.count();
    }
  for (int k = 0; k < d; ++k) spread[k] = hi[k] > lo[k] ? hi[k] - lo[k] : 1;
  // The contact sheet: rows the second parameter, columns the first.
  const int rows = d >= 2 ? grid : 1, cell_w = set->width, cell_h = set->height, gap = 6;
  cv::Mat sheet(rows * (cell_h + gap) + gap, grid * (cell_w + gap) + gap, CV_8UC3, cv::Scalar(40, 40, 40));
  int framed = 0;
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < grid; ++c) {
      std::vector<double> p = mean;
      p[0] = lo[0] + spread[0] * c / (grid - 1);
      if (d >= 2) p[1] = lo[1] + spread[1] * r / (grid - 1);
      auto pic = Render(*set, p, spread, map->Evaluate(p));
      if (!pic.ok()) return Fail(pic.status());
      const cv::Rect at(gap + c * (cell_w + gap), gap + r * (cell_h + gap), cell_w, cell_h);
      AsMat(*pic).copyTo(sheet(at));
      for (size_t i = 0; i < set->examples.count(); ++i) {
        bool same = true;
        for (int k = 0; k < d && k < 2; ++k)
          same &= std::abs(set->examples.params[i * d + k] - p[k]) < 1e-6 * spread[k];
        if (same) {
          cv::rectangle(sheet, at, cv::Scalar(0, 200, 255), 3);
          ++framed;
          break;
        }
      }
    }
  const Status ws = WritePicture(a.options.at("-o"), sheet);
  if (!ws.ok()) return Fail(ws);
  if (a.options.count("--video")) {
    auto sink = VideoSink::Create(a.options.at("--video"), set->width, set->height, 25, 1);
    if (!sink.ok()) return Fail(sink.status());
    for (int f = 0; f < path_frames; ++f) {
      // A loop around the middle of the examples' range, through 80 % of it.
      const double u = 2 * kPi * f / path_frames;
      std::vector<double> p = mean;
      p[0] = lo[0] + spread[0] * (0.5 + 0.4 * std::cos(u));
      if (d >= 2) p[1] = lo[1] + spread[1] * (0.5 + 0.4 * std::sin(u));
      auto pic = Render(*set, p, spread, map->Evaluate(p));
      if (!pic.ok()) return Fail(pic.status());
      const Status st = (*sink)->Write(AsMat(*pic));
      if (!st.ok()) return Fail(st);
    }
    const Status st = (*sink)->Close();
    if (!st.ok()) return Fail(st);
  }
  std::printf("learned %zu knots from %zu examples; %d x %d sheet (%d examples framed) in %s\n",
              map->knot_count(), set->examples.count(), grid, rows, framed, a.options.at("-o").c_str());
  return 0;
}

int HeadExamplesCommand(const Args& a) {
  if (!a.options.count("-o")) return Fail("animate head-examples needs -o EX.json");
  const HeadCamera cam;
  json j;
  j["width"] = cam.width;
  j["height"] = cam.height;
  j["param_names"] = {"rotation_deg", "expression"};
  j["edges"] = json::array();
  for (const auto& [p, q] : HeadEdges()) j["edges"].push_back({p, q});
  j["examples"] = json::array();
  for (const auto& [rot, expr] : std::vector<std::pair<double, double>>{{0, 0}, {60, 0}, {0, 1}, {60, 1}, {30, 0.5}})
    j["examples"].push_back({{"params", {rot, expr}}, {"knots", KnotsTo(HeadKnots(rot, expr, cam))}});
  const Status st = WriteTextFile(a.options.at("-o"), j.dump(1));
  if (!st.ok()) return Fail(st);
  std::printf("5 examples of %zu knots in %s\n", HeadKnots(0, 0, cam).size(), a.options.at("-o").c_str());
  return 0;
}

// ---------------------------------------------------------------------------

Result<std::vector<Knot>> KnotsFile(const std::string& path) {
  json j;
  KNOTCAST_RETURN_IF_ERROR(ReadJson(path, &j));
  return KnotsFrom(j.value("knots", json()), path);
}

int Retarget(const Args& a) {
  if (!a.options.count("--prototype") || !a.options.count("--target") || !a.options.count("-o"))
    return Fail("animate retarget needs --prototype VIDEO, --target IMAGE and -o OUT");
  DeformationMode mode = DeformationMode::kScaleModulated;
  double max_frames = 0, smoothing = kRetargetSmoothing;
  std::string err;
  if (!ChoiceOption(a, "--mode", {{"scaled", DeformationMode::kScaleModulated}, {"parallel", DeformationMode::kParallel}},
                    &mode, &err) ||
      !NumberOption(a, "--frames", 0, 1e7, &max_frames, &err) || !NumberOption(a, "--smooth", 0, 1e3, &smoothing, &err))
    return Fail(err);
  if (a.options.count("--prototype-knots") && !a.options.count("--target-knots"))
    return Fail("--prototype-knots needs --target-knots (the same points on the target)");
  auto target = LoadPicture(a.options.at("--target"));
  if (!target.ok()) return Fail(target.status());
  auto source = VideoSource::Open(a.options.at("--prototype"));
  if (!source.ok()) return Fail(source.status());
  TrackerConfig tc;
  tc.face_share = 0.8;
  tc.reseed_fraction = 1.0;  // the correspondence is for these knots: never replace them
  auto tracker = Tracker::Create(tc);
  if (!tracker.ok()) return Fail(tracker.status());
  cv::Mat first;
  if (!(*source)->Read(&first)) return Fail("cannot read " + a.options.at("--prototype"));
  const FrameView first_view{first.data, first.cols, first.rows, std::ptrdiff_t(first.step)};
  Result<KnotSet> seeded = Status(InvalidArgument("unset"));
  if (a.options.count("--prototype-knots")) {
    auto pk = KnotsFile(a.options.at("--prototype-knots"));
    if (!pk.ok()) return Fail(pk.status());
    seeded = (*tracker)->Relocate(first_view, *pk, first_view);
  } else {
    seeded = (*tracker)->Track(first_view);
  }
  if (!seeded.ok()) return Fail(seeded.status());
  // Which prototype knots drive the target, and where they are on it.
  std::vector<size_t> used;
  std::vector<Knot> target_ref;
  if (a.options.count("--target-knots")) {
    auto tk = KnotsFile(a.options.at("--target-knots"));
    if (!tk.ok()) return Fail(tk.status());
    if (tk->size() != seeded->knots.size())
      return Fail("--target-knots has " + std::to_string(tk->size()) + " knots, the prototype " +
                  std::to_string(seeded->knots.size()));
    for (size_t i = 0; i < tk->size(); ++i) used.push_back(i);
    target_ref = *tk;
  } else {
    auto match = MatchFaceKnots(first_view, seeded->knots, target->view());
    if (!match.ok()) return Fail(match.status().message() + " (give --target-knots)");
    for (size_t i = 0; i < match->knots.size(); ++i)
      if (match->in_face[i]) used.push_back(i), target_ref.push_back(match->knots[i]);
    std::fprintf(stderr, "knotcast: note: %zu of %zu knots on the face, aligned by %s\n", used.size(),
                 match->knots.size(), match->aligned_by_eyes ? "the eyes" : "the face boxes");
  }
  auto pick = [&](const std::vector<Knot>& all) {
    std::vector<Knot> k;
    for (size_t i : used) k.push_back(all[i]);
    return k;
  };
  auto deform = ParallelDeformation::Create(pick(seeded->knots), target_ref, mode);
  if (!deform.ok()) return Fail(deform.status());
  const KnotView view{*target, target_ref};
  const bool side = a.flags.count("--side-by-side") > 0;
  const int proto_w = side ? int(std::lround(double(first.cols) * target->height / first.rows)) : 0;
  auto sink = VideoSink::Create(a.options.at("-o"), target->width + proto_w, target->height, (*source)->fps_num(),
                                (*source)->fps_den());
  if (!sink.ok()) return Fail(sink.status());
  cv::Mat frame = first, out;
  size_t n = 0, folded_frames = 0;
  double folded_sum = 0, folded_max = 0;
  do {
    KnotSet ks;
    if (n == 0) {
      ks = *seeded;
    } else {
      auto t = (*tracker)->Track(FrameView{frame.data, frame.cols, frame.rows, std::ptrdiff_t(frame.step)});
      if (!t.ok()) return Fail(t.status());
      ks = std::move(t).value();
    }
    auto deformed = deform->Apply(pick(ks.knots));
    if (!deformed.ok()) return Fail(deformed.status());
    auto moved = SmoothDisplacements(target_ref, *deformed, smoothing);
    if (!moved.ok()) return Fail(moved.status());
    auto pic = WarpView(view, *moved, WarpMethod::kMesh);
    if (!pic.ok()) return Fail(pic.status());
    const double folded = FoldedTriangleShare(view, *moved);
    folded_sum += folded, folded_max = std::max(folded_max, folded), folded_frames += folded > 0;
    if (side) {
      cv::Mat small;
      cv::resize(frame, small, cv::Size(proto_w, target->height), 0, 0, cv::INTER_AREA);
      cv::hconcat(small, AsMat(*pic), out);
    } else {
      out = AsMat(*pic);
    }
    const Status st = (*sink)->Write(out);
    if (!st.ok()) return Fail(st);
    ++n;
  } while ((max_frames == 0 || n < size_t(max_frames)) && (*source)->Read(&frame));
  const Status st = (*sink)->Close();
  if (!st.ok()) return Fail(st);
  std::printf("%zu frames, %zu knots driving the target (size ratio %.2f), in %s; mesh folded in %zu frames\n"
              "(triangles turned over: mean %.2f %%, worst %.2f %%)\n",
              n, used.size(), deform->size_ratio(), a.options.at("-o").c_str(), folded_frames,
              100 * folded_sum / double(n), 100 * folded_max);
  return 0;
}

}  // namespace

bool ParseKernel(const std::string& name, RbfKernel* kernel) {
  static const std::pair<const char*, RbfKernel> kNames[] = {
      {"gaussian", RbfKernel::kGaussian},         {"multiquadric", RbfKernel::kMultiquadric},
      {"inverse-multiquadric", RbfKernel::kInverseMultiquadric}, {"thin-plate", RbfKernel::kThinPlateSpline},
      {"cubic", RbfKernel::kPolyharmonic3}};
  for (const auto& [n, k] : kNames)
    if (name == n) return *kernel = k, true;
  return false;
}

int Animate(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2,
             {"-o", "--every", "--frames", "--knots", "--keys", "--fps", "--kernel", "--shape", "--warp", "--examples",
              "--grid", "--video", "--path-frames", "--network", "--prototype", "--target", "--target-knots",
              "--prototype-knots", "--mode", "--smooth"},
             {"--no-face", "--side-by-side"}, &a, &err))
    return Fail(err);
  if (a.flags.count("help")) return std::fputs(kAnimateHelp, stdout), 0;
  if (a.positional.empty()) return Fail("animate needs a command: keys, inbetween, learn, head-examples or retarget");
  const std::string sub = a.positional[0];
  if (sub != "keys" && a.positional.size() > 1) return Fail("animate " + sub + " takes no argument " + a.positional[1]);
  if (sub == "keys") return Keys(a);
  if (sub == "inbetween") return Inbetween(a);
  if (sub == "learn") return Learn(a);
  if (sub == "head-examples") return HeadExamplesCommand(a);
  if (sub == "retarget") return Retarget(a);
  return Fail("unknown animate command " + sub + " (keys, inbetween, learn, head-examples, retarget)");
}

}  // namespace knotcast::demo
