#include "animation_suite.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "knotcast/face_match.h"
#include "knotcast/tracker.h"
#include "quality.h"
#include "video_io.h"
#include "wire_models.h"

namespace knotcast::demo {
namespace {

constexpr double kPi = 3.14159265358979323846;

double Distance(const Knot& a, const Knot& b) { return std::hypot(double(a.x) - b.x, double(a.y) - b.y); }

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  const size_t i = std::min(v.size() - 1, size_t(q * double(v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + long(i), v.end());
  return v[i];
}

const char* KernelName(RbfKernel k) {
  switch (k) {
    case RbfKernel::kGaussian: return "gaussian";
    case RbfKernel::kMultiquadric: return "multiquadric";
    case RbfKernel::kInverseMultiquadric: return "inverse-multiquadric";
    case RbfKernel::kThinPlateSpline: return "thin-plate";
    case RbfKernel::kPolyharmonic3: return "cubic";
  }
  return "?";
}


// Mean SSIM of two grey pictures (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5).
double Ssim(const cv::Mat& a8, const cv::Mat& b8) {
  cv::Mat a, b;
  a8.convertTo(a, CV_64F);
  b8.convertTo(b, CV_64F);
  const double c1 = 6.5025, c2 = 58.5225;
  auto blur = [](const cv::Mat& m) {
    cv::Mat o;
    cv::GaussianBlur(m, o, cv::Size(11, 11), 1.5);
    return o;
  };
  const cv::Mat ma = blur(a), mb = blur(b);
  const cv::Mat va = blur(a.mul(a)) - ma.mul(ma), vb = blur(b.mul(b)) - mb.mul(mb), cov = blur(a.mul(b)) - ma.mul(mb);
  cv::Mat num = (2 * ma.mul(mb) + c1).mul(2 * cov + c2), den = (ma.mul(ma) + mb.mul(mb) + c1).mul(va + vb + c2);
  cv::Mat s;
  cv::divide(num, den, s);
  return cv::mean(s)[0];
}


}  // namespace

// ---------------------------------------------------------------------------
// Multi-D

std::vector<std::pair<double, double>> HeadExampleParams() { return {{0, 0}, {60, 0}, {0, 1}, {60, 1}, {30, 0.5}}; }

Result<std::vector<MultiDRow>> RunMultiD() {
  KnotExamples ex;
  ex.dims = 2;
  for (const auto& [rot, expr] : HeadExampleParams()) {
    ex.params.push_back(rot), ex.params.push_back(expr);
    ex.knots.push_back(HeadKnots(rot, expr));
  }
  const double size = HeadSize();
  std::vector<MultiDRow> rows;
  for (RbfKernel kernel : {RbfKernel::kGaussian, RbfKernel::kMultiquadric, RbfKernel::kInverseMultiquadric,
                           RbfKernel::kThinPlateSpline, RbfKernel::kPolyharmonic3}) {
    for (const char* network : {"rbf", "rbf-cv", "hyperbf"}) {
      KnotMapSettings s;
      s.kernel = kernel;
      s.network = std::string(network) == "hyperbf" ? KnotNetwork::kHyperBf : KnotNetwork::kRbf;
      s.cross_validate = std::string(network) == "rbf-cv";
      auto map = KnotMap::Learn(ex, s);
      if (!map.ok()) return Status(map.status().code(), std::string(KernelName(kernel)) + " " + network + ": " +
                                                            map.status().message());
      double sum = 0, worst = 0;
      size_t n = 0;
      for (int i = 0; i <= 10; ++i)
        for (int j = 0; j <= 10; ++j) {
          const double rot = 6.0 * i, expr = 0.1 * j;
          bool example = false;
          for (const auto& [r, e] : HeadExampleParams()) example |= std::abs(r - rot) < 1e-9 && std::abs(e - expr) < 1e-9;
          if (example) continue;
          const std::vector<Knot> truth = HeadKnots(rot, expr), got = map->Evaluate({rot, expr});
          for (size_t k = 0; k < truth.size(); ++k) {
            const double d = Distance(truth[k], got[k]);
            sum += d, worst = std::max(worst, d), ++n;
          }
        }
      MultiDRow row;
      row.kernel = KernelName(kernel);
      row.network = network;
      row.mean_error_px = sum / double(n);
      row.max_error_px = worst;
      row.mean_error_pct = 100.0 * row.mean_error_px / size;
      rows.push_back(row);
    }
  }
  return rows;
}

// ---------------------------------------------------------------------------
// 1-D

Result<InbetweenResult> RunInbetween(const std::string& clip, int every, size_t max_frames, const std::string& work_dir,
                                     const KnotMapSettings& settings) {
  if (every < 2 || every > 1000) return InvalidArgument("in-betweening: --every must be 2..1000");
  auto source = VideoSource::Open(clip);
  if (!source.ok()) return source.status();
  auto tracker = Tracker::Create(TrackerConfig{});
  if (!tracker.ok()) return tracker.status();
  std::vector<Image> frames;
  std::vector<KnotSet> knots;
  cv::Mat m;
  while ((max_frames == 0 || frames.size() < max_frames) && (*source)->Read(&m)) {
    Image im = FromMat(m);
    // A black or flat frame has no corners: seed again until one has.
    auto k = knots.empty() || knots.back().knots.empty() ? (*tracker)->Reseed(im.view()) : (*tracker)->Track(im.view());
    if (!k.ok()) return k.status();
    frames.push_back(std::move(im));
    knots.push_back(std::move(k).value());
  }
  InbetweenResult r;
  r.clip = clip;
  r.frames = frames.size();
  if (frames.size() < size_t(every) + 1) return InvalidArgument("in-betweening: the clip is too short");
  const int w = frames[0].width, h = frames[0].height;
  const std::string src_path = work_dir + "/inbetween_source.y4m", out_path = work_dir + "/inbetween_rebuilt.y4m";
  const std::string hold_path = work_dir + "/inbetween_hold.y4m", fade_path = work_dir + "/inbetween_fade.y4m";
  auto src_sink = VideoSink::Create(src_path, w, h, (*source)->fps_num(), (*source)->fps_den());
  auto out_sink = VideoSink::Create(out_path, w, h, (*source)->fps_num(), (*source)->fps_den());
  auto hold_sink = VideoSink::Create(hold_path, w, h, (*source)->fps_num(), (*source)->fps_den());
  auto fade_sink = VideoSink::Create(fade_path, w, h, (*source)->fps_num(), (*source)->fps_den());
  for (auto* s : {&src_sink, &out_sink, &hold_sink, &fade_sink})
    if (!s->ok()) return s->status();
  std::vector<double> errors;
  size_t knots_total = 0;
  // Runs of frames with one set of knots.
  for (size_t a = 0; a < frames.size();) {
    size_t b = a;
    if (knots[a].knots.empty()) {
      ++a;
      continue;
    }
    while (b + 1 < frames.size() && knots[b + 1].generation == knots[a].generation &&
           knots[b + 1].knots.size() == knots[a].knots.size())
      ++b;
    std::vector<InbetweenKey> keys;
    for (size_t f = a; f <= b; f += size_t(every)) keys.push_back({double(f), {frames[f], knots[f].knots}});
    const size_t last_key = a + (keys.size() - 1) * size_t(every);
    if (keys.size() >= 2) {
      auto in = Inbetweener::Create(keys, settings, WarpMethod::kMesh);
      if (!in.ok()) return in.status();
      r.keys += keys.size();
      for (size_t f = a; f < last_key; ++f) {
        if ((f - a) % size_t(every) == 0) continue;
        const std::vector<Knot> got = in->KnotsAt(double(f));
        for (size_t k = 0; k < got.size(); ++k) errors.push_back(Distance(got[k], knots[f].knots[k]));
        knots_total += got.size();
        auto picture = in->FrameAt(double(f));
        if (!picture.ok()) return picture.status();
        const size_t k0 = a + (f - a) / size_t(every) * size_t(every), k1 = k0 + size_t(every);
        const double t = double(f - k0) / every;
        cv::Mat fade;
        cv::addWeighted(AsMat(frames[k0]), 1 - t, AsMat(frames[k1]), t, 0, fade);
        KNOTCAST_RETURN_IF_ERROR((*src_sink)->Write(AsMat(frames[f])));
        KNOTCAST_RETURN_IF_ERROR((*out_sink)->Write(AsMat(*picture)));
        KNOTCAST_RETURN_IF_ERROR((*hold_sink)->Write(AsMat(frames[k0])));
        KNOTCAST_RETURN_IF_ERROR((*fade_sink)->Write(fade));
        ++r.inbetweens;
      }
    }
    a = b + 1;
  }
  for (auto* s : {&src_sink, &out_sink, &hold_sink, &fade_sink}) KNOTCAST_RETURN_IF_ERROR((**s)->Close());
  if (r.inbetweens == 0) return InvalidArgument("in-betweening: no run of tracked frames holds two keys");
  r.knots = knots_total / r.inbetweens;
  r.median_error_px = Quantile(errors, 0.5);
  r.p90_error_px = Quantile(errors, 0.9);
  auto q = MeasureQuality(src_path, out_path);
  if (!q.ok()) return q.status();
  auto qh = MeasureQuality(src_path, hold_path);
  if (!qh.ok()) return qh.status();
  auto qf = MeasureQuality(src_path, fade_path);
  if (!qf.ok()) return qf.status();
  r.ssim = q->ssim, r.psnr = q->psnr, r.ssim_hold = qh->ssim, r.psnr_hold = qh->psnr, r.ssim_fade = qf->ssim;
  return r;
}

// ---------------------------------------------------------------------------
// Retargeting accuracy

Result<RetargetAccuracy> RunRetargetAccuracy(const std::string& face_clip) {
  auto source = VideoSource::Open(face_clip);
  if (!source.ok()) return source.status();
  TrackerConfig tc;
  tc.face_share = 0.8;
  auto tracker = Tracker::Create(tc);
  if (!tracker.ok()) return tracker.status();
  // The first frame with a face is the prototype's reference.
  cv::Mat first;
  Image proto;
  Result<KnotSet> seeded = Status(InvalidArgument("unset"));
  for (int f = 0;; ++f) {
    if (f == 300 || !(*source)->Read(&first))
      return InvalidArgument("retarget: no face in the first 300 frames of " + face_clip);
    proto = FromMat(first);
    seeded = (*tracker)->Reseed(proto.view());
    if (!seeded.ok()) return seeded.status();
    if ((*tracker)->face().width > 0) break;
  }
  const FaceBox face = (*tracker)->face();
  const double fcx = face.x + face.width * 0.5, fcy = face.y + face.height * 0.5;

  // The target: the prototype under a known affine map A (similarity and a
  // sideways stretch about the face centre), darker and with less contrast.
  const double s = 0.8, ang = 6 * kPi / 180, stretch = 1.1;
  const cv::Point2d shift(0.06 * proto.width, 0.04 * proto.height);
  const cv::Matx22d L = cv::Matx22d(s * std::cos(ang), -s * std::sin(ang), s * std::sin(ang), s * std::cos(ang)) *
                        cv::Matx22d(stretch, 0, 0, 1);
  auto A = [&](const Knot& k) {
    const cv::Vec2d p = L * cv::Vec2d(k.x - fcx, k.y - fcy);
    return Knot{float(p[0] + fcx + shift.x), float(p[1] + fcy + shift.y)};
  };
  const cv::Matx22d Li = L.inv();
  cv::Mat mapx(proto.height, proto.width, CV_32F), mapy(proto.height, proto.width, CV_32F);
  for (int y = 0; y < proto.height; ++y)
    for (int x = 0; x < proto.width; ++x) {
      const cv::Vec2d p = Li * cv::Vec2d(x - fcx - shift.x, y - fcy - shift.y);
      mapx.at<float>(y, x) = float(p[0] + fcx), mapy.at<float>(y, x) = float(p[1] + fcy);
    }
  cv::Mat target_m;
  cv::remap(first, target_m, mapx, mapy, cv::INTER_LINEAR, cv::BORDER_REFLECT);
  target_m.convertTo(target_m, -1, 0.75, 20);
  const Image target = FromMat(target_m);

  // Knots on the face only: what drives the target.
  std::vector<Knot> R;
  std::vector<size_t> face_knots;
  for (size_t i = 0; i < seeded->knots.size(); ++i) {
    const Knot& k = seeded->knots[i];
    if (k.x >= face.x && k.x < face.x + face.width && k.y >= face.y && k.y < face.y + face.height)
      R.push_back(k), face_knots.push_back(i);
  }
  if (R.size() < 8) return InvalidArgument("retarget: too few knots on the face");
  std::vector<Knot> truth;
  for (const Knot& k : R) truth.push_back(A(k));

  RetargetAccuracy acc;
  acc.face_width_px = face.width * s * stretch;
  auto match = MatchFaceKnots(proto.view(), R, target.view());
  if (!match.ok()) return match.status();
  FaceMatchConfig no_flow;
  no_flow.refine_by_flow = false;
  auto match_sim = MatchFaceKnots(proto.view(), R, target.view(), no_flow);
  if (!match_sim.ok()) return match_sim.status();
  acc.eyes = match->aligned_by_eyes;
  std::vector<double> e, es;
  for (size_t i = 0; i < R.size(); ++i) e.push_back(Distance(match->knots[i], truth[i]));
  for (size_t i = 0; i < R.size(); ++i) es.push_back(Distance(match_sim->knots[i], truth[i]));
  acc.match_median_px = Quantile(e, 0.5);
  acc.match_p90_px = Quantile(e, 0.9);
  acc.match_similarity_median_px = Quantile(es, 0.5);

  // The same face in a later frame of the clip, where the tracker says where
  // each knot went: the correspondence on real footage (another pose and
  // expression of one face), against the tracked knots it did not repair.
  {
    KnotSet tracked = *seeded;
    cv::Mat later;
    Image later_image;
    for (int f = 0; f < kRealGapFrames && (*source)->Read(&later); ++f) {
      Image im = FromMat(later);
      auto t = (*tracker)->Track(im.view());
      if (!t.ok()) return t.status();
      if (t->generation != seeded->generation) break;  // a cut: the frame before is the last of the shot
      tracked = std::move(t).value();
      later_image = std::move(im);
      acc.real_gap_frames = f + 1;
    }
    if (acc.real_gap_frames > 0) {
      auto real = MatchFaceKnots(proto.view(), R, later_image.view());
      auto real_sim = MatchFaceKnots(proto.view(), R, later_image.view(), no_flow);
      if (real.ok() && real_sim.ok()) {
        std::vector<double> er, ers;
        for (size_t i = 0; i < R.size(); ++i) {
          if (tracked.repaired[face_knots[i]]) continue;
          er.push_back(Distance(real->knots[i], tracked.knots[face_knots[i]]));
          ers.push_back(Distance(real_sim->knots[i], tracked.knots[face_knots[i]]));
        }
        acc.real_match_median_px = Quantile(er, 0.5);
        acc.real_match_p90_px = Quantile(er, 0.9);
        acc.real_similarity_median_px = Quantile(ers, 0.5);
        acc.real_knots = er.size();
      }
    }
  }

  // The prototype's known motion over 2 s: the head moves and comes 10 %
  // closer, the jaw drops. The target's true motion is A of it.
  std::vector<std::vector<Knot>> motion;
  for (int t = 1; t <= 50; ++t) {
    const double u = t / 50.0, zoom = 1 + 0.1 * u, jaw = 0.08 * face.height * std::sin(kPi * u);
    const double tx = 0.05 * face.width * std::sin(2 * kPi * u), ty = -0.03 * face.height * u;
    std::vector<Knot> o;
    for (const Knot& k : R) {
      const double below = std::clamp((k.y - fcy) / (0.5 * face.height), 0.0, 1.0);
      o.push_back({float(fcx + zoom * (k.x - fcx) + tx), float(fcy + zoom * (k.y - fcy) + ty + jaw * below)});
    }
    motion.push_back(std::move(o));
  }
  for (const char* corr : {"by hand", "automatic"}) {
    const std::vector<Knot>& target_ref = std::string(corr) == "by hand" ? truth : match->knots;
    for (int variant = 0; variant < 3; ++variant) {
      const DeformationMode mode = variant == 0 ? DeformationMode::kParallel : DeformationMode::kScaleModulated;
      const double smoothing = variant == 2 ? kRetargetSmoothing : 0.0;
      auto d = ParallelDeformation::Create(R, target_ref, mode);
      if (!d.ok()) return d.status();
      std::vector<double> err;
      for (const auto& o : motion) {
        auto deformed = d->Apply(o);
        if (!deformed.ok()) return deformed.status();
        auto got = SmoothDisplacements(target_ref, *deformed, smoothing);
        if (!got.ok()) return got.status();
        for (size_t i = 0; i < o.size(); ++i) err.push_back(Distance((*got)[i], A(o[i])));
      }
      RetargetRow row;
      row.correspondence = corr;
      row.mode = variant == 0 ? "parallel" : variant == 1 ? "scale-modulated" : "scale-modulated, smoothed";
      row.median_error_px = Quantile(err, 0.5);
      row.p90_error_px = Quantile(err, 0.9);
      row.median_error_pct = 100 * row.median_error_px / acc.face_width_px;
      acc.rows.push_back(row);
    }
  }
  return acc;
}

// ---------------------------------------------------------------------------
// Naive pixels

Result<std::vector<NaivePixelRow>> RunNaivePixels(int examples, const std::string& picture_path) {
  if (examples < 4 || examples > 2000) return InvalidArgument("naive pixels: examples must be 4..2000");
  const CubeCamera cam;
  const int S = cam.size;
  auto grey_of = [&](const Image& im) {
    cv::Mat g;
    cv::cvtColor(AsMat(im), g, cv::COLOR_BGR2GRAY);
    return g;
  };
  RbfSamples pix, kn;
  pix.dims = kn.dims = 3;
  pix.outputs = S * S;
  kn.outputs = 16;
  for (const auto& d : SphereDirections(examples)) {
    const std::vector<Knot> k = CubeKnots(d, cam);
    const cv::Mat g = grey_of(DrawWire(k, CubeEdges(), S, S));
    for (double v : d) pix.x.push_back(v), kn.x.push_back(v);
    for (int i = 0; i < S * S; ++i) pix.y.push_back(g.data[i]);
    for (const Knot& q : k) kn.y.push_back(q.x), kn.y.push_back(q.y);
  }
  // The strip: eight directions on a tilted circle, between the examples.
  std::vector<std::array<double, 3>> strip;
  for (int i = 0; i < 8; ++i) {
    const double phi = 0.2 + 2 * kPi * i / 8;
    strip.push_back({std::cos(phi), 0.35, std::sin(phi)});
  }
  struct Net {
    std::string name;
    RbfSettings pixels, knots;
  };
  std::vector<Net> nets;
  for (double sigma : {0.15, 0.4, 1.0}) {
    Net n;
    char name[64];
    std::snprintf(name, sizeof name, "gaussian sigma %.2f", sigma);
    n.name = name;
    n.pixels.kernel = RbfKernel::kGaussian;
    n.pixels.shape = 1 / sigma;
    n.pixels.polynomial = RbfPolynomial::kNone;
    n.pixels.lambda = 1e-6;  // the widest Gaussian is near singular
    n.knots = n.pixels;
    n.knots.polynomial = RbfPolynomial::kLinear;
    nets.push_back(n);
  }
  {
    Net n;
    n.name = "multiquadric";
    n.pixels.kernel = RbfKernel::kMultiquadric;
    n.pixels.shape = 1;
    n.pixels.polynomial = RbfPolynomial::kConstant;
    n.knots = n.pixels;
    n.knots.polynomial = RbfPolynomial::kLinear;
    nets.push_back(n);
  }
  std::vector<cv::Mat> truth;
  for (const auto& d : strip) truth.push_back(grey_of(DrawWire(CubeKnots(d, cam), CubeEdges(), S, S)));
  std::vector<NaivePixelRow> rows;
  std::vector<std::pair<std::string, std::vector<cv::Mat>>> picture_rows = {{"truth", truth}};
  for (const char* learned : {"pixels", "knots"}) {
    for (const Net& net : nets) {
      const bool on_pixels = std::string(learned) == "pixels";
      auto model = RbfModel::Fit(on_pixels ? pix : kn, on_pixels ? net.pixels : net.knots);
      if (!model.ok()) return Status(model.status().code(), net.name + ": " + model.status().message());
      NaivePixelRow row;
      row.network = net.name;
      row.learned = learned;
      std::vector<cv::Mat> pics;
      double sq = 0, on_line_pred = 0, on_line_true = 0, ghost = 0, total = 0, ssim = 0;
      for (size_t i = 0; i < strip.size(); ++i) {
        std::vector<double> out(size_t(model->outputs()));
        model->Evaluate(strip[i].data(), out.data());
        cv::Mat g(S, S, CV_8U);
        if (on_pixels) {
          for (int p = 0; p < S * S; ++p) g.data[p] = uint8_t(std::clamp(std::lround(out[p]), 0l, 255l));
        } else {
          std::vector<Knot> k(8);
          for (int q = 0; q < 8; ++q) k[q] = {float(out[2 * q]), float(out[2 * q + 1])};
          g = grey_of(DrawWire(k, CubeEdges(), S, S));
        }
        cv::Mat lines = truth[i] > 64, far;
        cv::Mat not_lines = truth[i] <= 16;
        cv::distanceTransform(not_lines, far, cv::DIST_L2, 3);
        for (int p = 0; p < S * S; ++p) {
          const double d = double(g.data[p]) - truth[i].data[p];
          sq += d * d;
          total += g.data[p];
          if (lines.data[p]) on_line_pred += g.data[p], on_line_true += truth[i].data[p];
          if (far.at<float>(p / S, p % S) > 2.0f) ghost += g.data[p];
        }
        ssim += Ssim(g, truth[i]);
        pics.push_back(g);
      }
      row.rmse = std::sqrt(sq / (double(S) * S * strip.size()));
      row.brightness = on_line_true > 0 ? on_line_pred / on_line_true : 0;
      row.ghost_share = total > 0 ? ghost / total : 0;
      row.ssim = ssim / strip.size();
      rows.push_back(row);
      picture_rows.push_back({net.name + ", " + learned, pics});
    }
  }
  if (!picture_path.empty()) {
    const int scale = 2, cell = S * scale, gap = 4, label = 230;
    const int rows_n = int(picture_rows.size()), cols = int(strip.size());
    cv::Mat sheet(rows_n * (cell + gap) + gap, label + cols * (cell + gap), CV_8UC3, cv::Scalar(60, 60, 60));
    for (int r = 0; r < rows_n; ++r) {
      const int y = gap + r * (cell + gap);
      cv::putText(sheet, picture_rows[r].first, cv::Point(6, y + cell / 2 + 5), cv::FONT_HERSHEY_SIMPLEX, 0.45,
                  cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
      for (int c = 0; c < cols; ++c) {
        cv::Mat big, bgr;
        cv::resize(picture_rows[r].second[c], big, cv::Size(cell, cell), 0, 0, cv::INTER_NEAREST);
        cv::cvtColor(big, bgr, cv::COLOR_GRAY2BGR);
        bgr.copyTo(sheet(cv::Rect(label + c * (cell + gap), y, cell, cell)));
      }
    }
    KNOTCAST_RETURN_IF_ERROR(WritePicture(picture_path, sheet));
  }
  return rows;
}

// ---------------------------------------------------------------------------

JsonObject ToJson(const MultiDRow& r) {
  return JsonObject()
      .Add("kernel", r.kernel)
      .Add("network", r.network)
      .Add("mean_error_px", r.mean_error_px)
      .Add("max_error_px", r.max_error_px)
      .Add("mean_error_pct_of_head", r.mean_error_pct);
}

JsonObject ToJson(const InbetweenResult& r) {
  return JsonObject()
      .Add("clip", r.clip)
      .Add("frames", double(r.frames))
      .Add("keys", double(r.keys))
      .Add("inbetweens", double(r.inbetweens))
      .Add("knots", double(r.knots))
      .Add("median_error_px", r.median_error_px)
      .Add("p90_error_px", r.p90_error_px)
      .Add("ssim", r.ssim)
      .Add("psnr", r.psnr)
      .Add("ssim_hold_last_key", r.ssim_hold)
      .Add("psnr_hold_last_key", r.psnr_hold)
      .Add("ssim_crossfade", r.ssim_fade);
}

JsonObject ToJson(const RetargetAccuracy& r) {
  std::vector<JsonObject> rows;
  for (const auto& row : r.rows)
    rows.push_back(JsonObject()
                       .Add("correspondence", row.correspondence)
                       .Add("mode", row.mode)
                       .Add("median_error_px", row.median_error_px)
                       .Add("p90_error_px", row.p90_error_px)
                       .Add("median_error_pct_of_face", row.median_error_pct));
  return JsonObject()
      .Add("face_width_px", r.face_width_px)
      .Add("aligned_by_eyes", r.eyes ? 1.0 : 0.0)
      .Add("match_median_px", r.match_median_px)
      .Add("match_p90_px", r.match_p90_px)
      .Add("match_similarity_only_median_px", r.match_similarity_median_px)
      .Add("real_gap_frames", double(r.real_gap_frames))
      .Add("real_knots", double(r.real_knots))
      .Add("real_match_median_px", r.real_match_median_px)
      .Add("real_match_p90_px", r.real_match_p90_px)
      .Add("real_similarity_only_median_px", r.real_similarity_median_px)
      .Add("retargeted", rows);
}

JsonObject ToJson(const NaivePixelRow& r) {
  return JsonObject()
      .Add("network", r.network)
      .Add("learned", r.learned)
      .Add("rmse", r.rmse)
      .Add("brightness_on_lines", r.brightness)
      .Add("ghost_share", r.ghost_share)
      .Add("ssim", r.ssim);
}

}  // namespace knotcast::demo
