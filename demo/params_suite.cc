#include "params_suite.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "knotcast/encoder.h"

namespace knotcast::demo {

int CompactKnotStep(int width, int height) {
  return std::clamp(static_cast<int>(std::lround(DefaultKnotStep(width, height) * 7.0 / 3.0)), 1, int(kMaxQuantStep));
}

namespace {

// Encodes, decodes and measures one coding; `roi` is filled from the
// tracker's face when it is whole and a face was found.
Result<ParamsCoding> Measure(const ParamsConfig& c, const EncodeOptions& o, Region* roi) {
  const std::string kc = c.work_dir + "/params.kc", dec = c.work_dir + "/params.y4m";
  auto st = EncodeFile(c.input, kc, o);
  if (!st.ok()) return st.status();
  auto ds = DecodeFile(kc, dec);
  std::remove(kc.c_str());
  if (!ds.ok()) {
    std::remove(dec.c_str());
    return ds.status();
  }
  if (roi->whole()) *roi = FaceRegion(st->face.x, st->face.y, st->face.width, st->face.height, st->width, st->height);
  auto full = MeasureQuality(c.input, dec);
  Result<Quality> face = Quality{};
  if (full.ok() && !roi->whole()) face = MeasureQuality(c.input, dec, *roi);
  std::remove(dec.c_str());
  if (!full.ok()) return full.status();
  if (!face.ok()) return face.status();

  ParamsCoding r;
  r.step = o.quant_step;
  r.rd_lambda = o.rd_lambda >= 0 ? o.rd_lambda : EncoderConfig().knot_rd_lambda;
  r.knot_bits = o.knot_bits;
  r.face_weight = o.face_weight;
  r.packet_rate = o.packet_rate;
  r.history = o.history;
  r.width = st->width;
  r.height = st->height;
  r.frames = st->frames;
  r.knots = st->knots;
  r.keyframes = st->keyframes;
  r.updates = st->updates;
  const size_t param_frames = st->param_frames();
  const double packets = double(std::count_if(st->per_frame.begin(), st->per_frame.end(), [](const FrameStat& f) {
    return f.keyframe == KeyframeReason::kNone && !f.view_update && f.bytes > 1;
  }));
  double knot_sum = 0;
  for (const FrameStat& f : st->per_frame)
    if (f.keyframe == KeyframeReason::kNone && !f.view_update) knot_sum += double(f.knots);
  const double seconds = st->duration_s, param_bits = st->param_bytes * 8.0;
  r.fps = seconds > 0 ? st->frames / seconds : 0.0;
  r.mean_knots = param_frames ? knot_sum / param_frames : 0.0;
  r.param_bits_per_frame = param_frames ? param_bits / param_frames : 0.0;
  r.param_bits_per_packet = packets > 0 ? param_bits / packets : 0.0;
  r.packets_per_second = seconds > 0 ? packets / seconds : 0.0;
  r.param_kbps = seconds > 0 ? param_bits / seconds / 1000.0 : 0.0;
  r.kbps = st->kbps();
  r.ssim = full->ssim;
  r.face_ssim = roi->whole() ? 0.0 : face->ssim;
  return r;
}

}  // namespace

void ParamsCoding::AddTo(JsonObject* j) const {
  j->Add("frames", double(frames))
      .Add("width", double(width))
      .Add("height", double(height))
      .Add("fps", fps)
      .Add("knots", double(knots))
      .Add("mean_knots", mean_knots)
      .Add("param_bits_per_frame", param_bits_per_frame)
      .Add("param_bits_per_packet", param_bits_per_packet)
      .Add("packets_per_second", packets_per_second)
      .Add("param_kbps", param_kbps)
      .Add("kbps", kbps)
      .Add("keyframes", double(keyframes))
      .Add("updates", double(updates))
      .Add("step", double(step))
      .Add("rd_lambda", rd_lambda)
      .Add("knot_bits", knot_bits)
      .Add("face_weight", face_weight)
      .Add("packet_rate", packet_rate)
      .Add("history", history ? 1.0 : 0.0)
      .Add("ssim", ssim)
      .Add("face_ssim", face_ssim);
}

JsonObject ParamsPrecision::Json() const {
  JsonObject j;
  j.Add("step", double(knotcast.step))
      .Add("rd_lambda", knotcast.rd_lambda)
      .Add("knot_bits", knotcast.knot_bits)
      .Add("face_weight", knotcast.face_weight)
      .Add("packet_rate", knotcast.packet_rate)
      .Add("knotcast", knotcast.Json())
      .Add("simple", simple.Json())
      .Add("bit_ratio", bit_ratio())
      .Add("no_ssim_loss", no_ssim_loss() ? 1.0 : 0.0);
  return j;
}

JsonObject ParamsResult::Json() const {
  JsonObject j;
  j.Add("input", input);
  given.AddTo(&j);
  if (!roi.whole()) {
    JsonObject r;
    r.Add("x", roi.x).Add("y", roi.y).Add("width", roi.width).Add("height", roi.height);
    j.Add("roi", r);
  }
  std::vector<JsonObject> p;
  for (const ParamsPrecision& x : precisions) p.push_back(x.Json());
  j.Add("precisions", p);
  return j;
}

Result<ParamsResult> RunParams(const ParamsConfig& c) {
  ParamsResult out;
  out.input = c.input;
  out.roi = c.roi;
  EncodeOptions given = c.options;
  if (given.knots == 0) given.knots = 64;
  given.quiet = true;
  auto g = Measure(c, given, &out.roi);
  if (!g.ok()) return g.status();
  out.given = g.value();
  std::vector<KnotPrecision> precisions = c.precisions;
  if (precisions.empty()) {
    if (given.quant_step > 0) {
      precisions.push_back({given.quant_step, given.rd_lambda, given.knot_bits});
    } else {
      precisions.push_back({DefaultKnotStep(out.given.width, out.given.height), given.rd_lambda, given.knot_bits});
      precisions.push_back({CompactKnotStep(out.given.width, out.given.height), kCompactRdLambda, kCompactKnotBits,
                            kCompactPacketRate, kCompactFaceWeight});
    }
  }
  for (const KnotPrecision& precision : precisions) {
    ParamsPrecision p;
    EncodeOptions o = given;
    o.quant_step = precision.step;
    o.rd_lambda = precision.rd_lambda;
    o.knot_bits = precision.knot_bits;
    if (precision.packet_rate > 0) o.packet_rate = precision.packet_rate, o.packet_interval = 0;
    if (precision.face_weight > 0) o.face_weight = precision.face_weight;
    // A precision that is the options as given (a --step given) is that encode: not made twice.
    const bool as_given = o.quant_step == given.quant_step && o.rd_lambda == given.rd_lambda &&
                          o.knot_bits == given.knot_bits && o.face_weight == given.face_weight &&
                          o.packet_rate == given.packet_rate &&
                          o.packet_interval == given.packet_interval;
    auto k = as_given ? Result<ParamsCoding>(out.given) : Measure(c, o, &out.roi);
    if (!k.ok()) return k.status();
    // The simple coder: the tracker's knots from the frame before, no ceiling.
    o.rd_lambda = 0;
    o.knot_bits = 0;
    o.face_weight = 1;
    o.history = false;
    auto s = Measure(c, o, &out.roi);
    if (!s.ok()) return s.status();
    p.knotcast = k.value();
    p.simple = s.value();
    out.precisions.push_back(p);
  }
  return out;
}

}  // namespace knotcast::demo
