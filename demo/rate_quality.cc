#include "rate_quality.h"

#include <sys/stat.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>

#include "rd_plot.h"
#include "synthetic_clip.h"
#include "video_io.h"

namespace knotcast::demo {
namespace {

using Clock = std::chrono::steady_clock;

double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

struct CodecLadder {
  int worst, best, step;  // constant-quality settings, worst (cheapest) first
};

CodecLadder LadderOf(ClassicalCodec c) {
  switch (c) {
    case ClassicalCodec::kX264:
    case ClassicalCodec::kX264Rt: return {51, 10, 3};
    case ClassicalCodec::kVp9:
    case ClassicalCodec::kAv1: return {63, 10, 4};
  }
  return {51, 10, 3};
}

const char* Extension(ClassicalCodec c) {
  switch (c) {
    case ClassicalCodec::kX264:
    case ClassicalCodec::kX264Rt: return "264";
    case ClassicalCodec::kVp9: return "ivf";
    case ClassicalCodec::kAv1: return "obu";
  }
  return "bin";
}

// ffmpeg's arguments for one constant-quality encode with a single keyframe.
std::string EncoderArgs(ClassicalCodec c, int crf) {
  const std::string q = std::to_string(crf);
  const std::string one_key = " -g 100000 -keyint_min 100000";
  switch (c) {
    case ClassicalCodec::kX264:
      return "-c:v libx264 -preset veryslow -tune ssim -crf " + q + one_key + " -sc_threshold 0 -threads 1 -f h264";
    case ClassicalCodec::kX264Rt:
      return "-c:v libx264 -preset veryfast -tune zerolatency -crf " + q + one_key + " -sc_threshold 0 -threads 1 -f h264";
    case ClassicalCodec::kVp9:
      return "-c:v libvpx-vp9 -deadline good -cpu-used 2 -crf " + q + " -b:v 0" + one_key +
             " -threads 1 -row-mt 0 -f ivf";
    case ClassicalCodec::kAv1:
      return "-c:v libaom-av1 -usage good -cpu-used 4 -crf " + q + " -b:v 0" + one_key + " -threads 1 -row-mt 0 -f obu";
  }
  return "";
}

// The stream's payload: everything for Annex B and OBU streams; an IVF file
// less its 32-byte header and each frame's 12-byte header.
Result<uint64_t> PayloadBytes(const std::string& path, ClassicalCodec c) {
  std::error_code ec;
  const uint64_t size = std::filesystem::file_size(path, ec);
  if (ec) return IoError("cannot read " + path);
  if (c != ClassicalCodec::kVp9) return size;
  std::ifstream f(path, std::ios::binary);
  unsigned char h[32];
  if (!f.read(reinterpret_cast<char*>(h), 32) || std::string(reinterpret_cast<char*>(h), 4) != "DKIF")
    return IoError(path + " is not an IVF file");
  const uint32_t header = h[6] | (h[7] << 8);
  if (header < 32 || header > size) return IoError(path + ": bad IVF header size");
  f.seekg(header);
  uint64_t payload = 0, at = header;
  unsigned char fh[12];
  while (f.read(reinterpret_cast<char*>(fh), 12)) {
    const uint64_t n = uint64_t(fh[0]) | uint64_t(fh[1]) << 8 | uint64_t(fh[2]) << 16 | uint64_t(fh[3]) << 24;
    if (at + 12 + n > size) return IoError(path + ": IVF frame runs past the end");
    payload += n;
    at += 12 + n;
    f.seekg(int64_t(at));
  }
  return payload;
}

// How a classical codec may spend fewer bits than its ladder's floor: a
// smaller picture (divisor of the size) and fewer frames (every step-th).
struct Variant {
  int size = 1, step = 1;
  std::string Name() const {
    std::string n;
    if (size > 1) n += ", 1/" + std::to_string(size) + " size";
    if (step > 1) n += ", 1/" + std::to_string(step) + " rate";
    return n;
  }
};
constexpr Variant kVariants[] = {{1, 1}, {2, 1}, {2, 2}, {4, 2}, {4, 4}};

Status RunLogged(const std::string& cmd, const std::string& log, const std::string& what) {
  const int rc = std::system((cmd + " >> " + ShellQuote(log) + " 2>&1").c_str());
  if (rc != 0) return IoError(what + " failed (see " + log + ")");
  return Status::Ok();
}

std::string Base(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? path : path.substr(slash + 1);
}

// The job count and the clock, for the progress line.
struct Progress {
  const RateQualityConfig* config;
  Clock::time_point start = Clock::now();
  int done = 0, total = 0;
  void Say(const std::string& what) const {
    if (!config->progress) return;
    const double elapsed = Since(start);
    char b[512];
    if (done > 0) {
      const double left = elapsed / done * std::max(0, total - done);
      std::snprintf(b, sizeof b, "[%d/~%d] %s  (%.0f s elapsed, about %.0f s left)", done + 1, total, what.c_str(),
                    elapsed, left);
    } else {
      std::snprintf(b, sizeof b, "[%d/~%d] %s", done + 1, total, what.c_str());
    }
    config->progress(b);
  }
};

Result<Quality> Measure(const std::string& src, const std::string& distorted, const Region& region) {
  return MeasureQuality(src, distorted, region);
}

Result<RatePoint> MeasurePoint(const std::string& src, const std::string& distorted, const Region& face, RatePoint p) {
  auto full = Measure(src, distorted, {});
  if (!full.ok()) return full.status();
  p.full = full.value();
  if (!face.whole()) {
    auto f = Measure(src, distorted, face);
    if (!f.ok()) return f.status();
    p.face = f.value();
  }
  return p;
}

// Whether a codec's ladder now reaches past knotcast's points: a rate above
// the highest and a quality above the best, full frame and face.
bool Covers(const CodecCurve& codec, const CodecCurve& knotcast, bool face) {
  if (codec.points.empty()) return false;
  double kr = 0, ks = 0, kf = 0;
  for (const RatePoint& p : knotcast.points) kr = std::max(kr, p.kbps), ks = std::max(ks, p.full.ssim), kf = std::max(kf, p.face.ssim);
  const RatePoint& last = codec.points.back();
  return last.kbps >= 1.2 * kr && last.full.ssim > ks && (!face || last.face.ssim > kf);
}

JsonObject QualityJson(const Quality& q) {
  JsonObject j;
  j.Add("ssim", q.ssim).Add("psnr", q.psnr);
  return j;
}

JsonObject PointJson(const RatePoint& p, bool face) {
  JsonObject j;
  j.Add("setting", p.setting).Add("kbps", p.kbps).Add("ssim", p.full.ssim).Add("psnr", p.full.psnr);
  if (face) j.Add("face_ssim", p.face.ssim).Add("face_psnr", p.face.psnr);
  j.Add("encode_seconds", p.seconds);
  return j;
}

double JsonNumber(const Result<double>& r) { return r.ok() ? r.value() : std::nan(""); }

std::string Number(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

std::string Cell(const Result<double>& r, const char* format) {
  if (!r.ok()) return "n/a";
  char b[64];
  std::snprintf(b, sizeof b, format, r.value());
  return b;
}

std::string MarkdownReport(const std::vector<ClipResult>& clips) {
  std::string md = "# knotcast rate-quality report\n\n";
  md += "Bitrate: file bytes x 8 / duration (knotcast: the .kc file; others: the raw stream). Quality: FFmpeg's ssim "
        "and psnr filters on yuv420p over every frame. BD-rate: knotcast against each codec (PCHIP, over the range both "
        "cover; negative = knotcast needs fewer bits). Saving: the rate the codec needs for knotcast's SSIM over "
        "knotcast's rate.\n\n";
  char b[512];
  for (const ClipResult& c : clips) {
    const bool face = !c.face.whole();
    std::snprintf(b, sizeof b, "## %s (%dx%d, %zu frames, %.2f s)\n\n", Base(c.input).c_str(), c.width, c.height,
                  c.frames, c.duration_s);
    md += b;
    if (face) {
      std::snprintf(b, sizeof b, "Face region %d,%d,%dx%d. ", c.face.x, c.face.y, c.face.width, c.face.height);
      md += b;
    }
    std::snprintf(b, sizeof b, "Frozen first frame: SSIM %.4f, PSNR %.2f dB", c.frozen_full.ssim, c.frozen_full.psnr);
    md += b;
    if (face) std::snprintf(b, sizeof b, "; face SSIM %.4f.\n\n", c.frozen_face.ssim), md += b;
    else md += ".\n\n";
    md += face ? "| codec | setting | kbit/s | SSIM | PSNR dB | face SSIM | face PSNR dB |\n|---|---|---|---|---|---|---|\n"
               : "| codec | setting | kbit/s | SSIM | PSNR dB |\n|---|---|---|---|---|\n";
    auto row = [&](const std::string& codec, const RatePoint& p) {
      if (face)
        std::snprintf(b, sizeof b, "| %s | %s | %.2f | %.4f | %.2f | %.4f | %.2f |\n", codec.c_str(), p.setting.c_str(),
                      p.kbps, p.full.ssim, p.full.psnr, p.face.ssim, p.face.psnr);
      else
        std::snprintf(b, sizeof b, "| %s | %s | %.2f | %.4f | %.2f |\n", codec.c_str(), p.setting.c_str(), p.kbps,
                      p.full.ssim, p.full.psnr);
      md += b;
    };
    for (const RatePoint& p : c.knotcast.points) row(c.knotcast.codec, p);
    std::vector<const CodecCurve*> against;
    for (const CodecCurve& k : c.classical) {
      against.push_back(&k);
      for (const RatePoint& p : k.points) row(k.codec, p);
    }
    for (const CodecCurve& k : c.classical_any_size) {
      against.push_back(&k);
      // Its points at the clip's size and rate are the plain ladder's, listed above.
      for (const RatePoint& p : k.points)
        if (p.setting.find("size") != std::string::npos || p.setting.find("rate") != std::string::npos) row(k.codec, p);
    }
    md += "\nBD-rate of knotcast against each codec:\n\n";
    md += face ? "| against | BD-rate SSIM | BD-rate PSNR | BD-rate face SSIM |\n|---|---|---|---|\n"
               : "| against | BD-rate SSIM | BD-rate PSNR |\n|---|---|---|\n";
    for (const CodecCurve* kp : against) {
      const CodecCurve& k = *kp;
      md += "| " + k.codec + " | " + Cell(BdRate(k.Curve(false, false), c.knotcast.Curve(false, false)), "%+.1f %%") +
            " | " + Cell(BdRate(k.Curve(false, true), c.knotcast.Curve(false, true)), "%+.1f %%");
      if (face) md += " | " + Cell(BdRate(k.Curve(true, false), c.knotcast.Curve(true, false)), "%+.1f %%");
      md += " |\n";
    }
    md += "\nSaving at equal SSIM (the codec's rate for knotcast's SSIM / knotcast's rate), full frame";
    md += face ? " / face:\n\n" : ":\n\n";
    md += "| knotcast point | kbit/s |";
    for (const CodecCurve* k : against) md += " " + k->codec + " |";
    md += "\n|---|---|";
    for (size_t i = 0; i < against.size(); ++i) md += "---|";
    md += "\n";
    for (const RatePoint& p : c.knotcast.points) {
      std::snprintf(b, sizeof b, "| %s | %.2f |", p.setting.c_str(), p.kbps);
      md += b;
      for (const CodecCurve* k : against) {
        md += " " + Cell(SavingAt(*k, p, false), "%.2fx");
        if (face) md += " / " + Cell(SavingAt(*k, p, true), "%.2fx");
        md += " |";
      }
      md += "\n";
    }
    md += "\n";
  }
  return md;
}

std::vector<PlotPanel> Panels(const std::vector<ClipResult>& clips) {
  std::vector<PlotPanel> panels;
  for (const ClipResult& c : clips) {
    for (int best_of = 0; best_of < 2; ++best_of) {
      if (best_of && c.classical_any_size.empty()) continue;
      for (int psnr = 0; psnr < 2; ++psnr) {
        PlotPanel p;
        p.title = Base(c.input) + (psnr ? ": rate - PSNR" : ": rate - SSIM") +
                  (best_of ? ", codecs at any size/rate (best)" : ", full frame");
        p.y_label = psnr ? "PSNR, dB" : "SSIM (All)";
        auto series = [&](const CodecCurve& k, bool front) {
          PlotSeries s;
          s.name = k.codec;
          for (const RatePoint& q : k.points) s.points.push_back({q.kbps, psnr ? q.full.psnr : q.full.ssim});
          if (front) s.points = ParetoFront(s.points);
          p.series.push_back(s);
        };
        series(c.knotcast, false);
        for (const CodecCurve& k : best_of ? c.classical_any_size : c.classical) series(k, best_of);
        p.has_baseline = true;
        p.baseline = psnr ? c.frozen_full.psnr : c.frozen_full.ssim;
        p.baseline_label = "frozen first frame";
        panels.push_back(p);
      }
    }
  }
  return panels;
}

}  // namespace

const char* CodecName(ClassicalCodec c) {
  switch (c) {
    case ClassicalCodec::kX264: return "x264";
    case ClassicalCodec::kX264Rt: return "x264rt";
    case ClassicalCodec::kVp9: return "vp9";
    case ClassicalCodec::kAv1: return "av1";
  }
  return "?";
}

bool ParseCodecs(const std::string& list, std::vector<ClassicalCodec>* out, std::string* error) {
  out->clear();
  size_t start = 0;
  while (start <= list.size()) {
    const size_t comma = std::min(list.find(',', start), list.size());
    const std::string name = list.substr(start, comma - start);
    bool found = false;
    for (ClassicalCodec c : {ClassicalCodec::kX264, ClassicalCodec::kX264Rt, ClassicalCodec::kVp9, ClassicalCodec::kAv1})
      if (name == CodecName(c)) {
        if (std::find(out->begin(), out->end(), c) == out->end()) out->push_back(c);
        found = true;
      }
    if (!found) {
      *error = "unknown codec '" + name + "' (x264, x264rt, vp9, av1)";
      return false;
    }
    start = comma + 1;
  }
  return !out->empty();
}

std::vector<RdPoint> CodecCurve::Curve(bool face, bool psnr) const {
  std::vector<RdPoint> c;
  for (const RatePoint& p : points) {
    const Quality& q = face ? p.face : p.full;
    c.push_back({p.kbps, psnr ? q.psnr : q.ssim});
  }
  return c;
}

Result<double> SavingAt(const CodecCurve& codec, const RatePoint& point, bool face) {
  if (!(point.kbps > 0)) return InvalidArgument("no rate");
  auto r = RateAtQuality(codec.Curve(face, false), face ? point.face.ssim : point.full.ssim);
  if (!r.ok()) return r.status();
  return r.value() / point.kbps;
}

JsonObject ClipResult::Json() const {
  const bool has_face = !face.whole();
  JsonObject j;
  j.Add("input", input).Add("width", double(width)).Add("height", double(height)).Add("frames", double(frames));
  j.Add("duration_s", duration_s);
  if (has_face) {
    JsonObject r;
    r.Add("x", double(face.x)).Add("y", double(face.y)).Add("width", double(face.width)).Add("height", double(face.height));
    j.Add("face", r).Add("frozen_face", QualityJson(frozen_face));
  }
  j.Add("frozen", QualityJson(frozen_full));
  std::vector<JsonObject> codecs;
  auto curve_json = [&](const CodecCurve& k, bool is_knotcast) {
    JsonObject c;
    c.Add("codec", k.codec);
    std::vector<JsonObject> pts;
    for (const RatePoint& p : k.points) {
      JsonObject pj = PointJson(p, has_face);
      if (!is_knotcast) {
        // nothing more per point
      }
      pts.push_back(pj);
    }
    c.Add("points", pts);
    if (!is_knotcast) {
      JsonObject bd;
      bd.Add("ssim", JsonNumber(BdRate(k.Curve(false, false), knotcast.Curve(false, false))))
          .Add("psnr", JsonNumber(BdRate(k.Curve(false, true), knotcast.Curve(false, true))));
      if (has_face) bd.Add("face_ssim", JsonNumber(BdRate(k.Curve(true, false), knotcast.Curve(true, false))));
      c.Add("knotcast_bd_rate_percent", bd);
      std::vector<JsonObject> savings;
      for (const RatePoint& p : knotcast.points) {
        JsonObject s;
        s.Add("knotcast_kbps", p.kbps).Add("full", JsonNumber(SavingAt(k, p, false)));
        if (has_face) s.Add("face", JsonNumber(SavingAt(k, p, true)));
        savings.push_back(s);
      }
      c.Add("saving_at_equal_ssim", savings);
    }
    codecs.push_back(c);
  };
  curve_json(knotcast, true);
  for (const CodecCurve& k : classical) curve_json(k, false);
  for (const CodecCurve& k : classical_any_size) curve_json(k, false);
  j.Add("codecs", codecs);
  return j;
}

Result<std::vector<ClipResult>> RunRateQuality(const RateQualityConfig& config) {
  if (config.inputs.empty()) return InvalidArgument("bench: no inputs");
  if (config.kbps.empty()) return InvalidArgument("bench: no knotcast rates");
  for (double k : config.kbps)
    if (!(k > 0 && k <= 10000)) return InvalidArgument("bench: rates must be in (0, 10000] kbit/s");
  std::error_code ec;
  std::filesystem::create_directories(config.out_dir, ec);
  if (ec) return IoError("cannot create " + config.out_dir);
  const std::string work = config.out_dir + "/scratch";
  std::filesystem::create_directories(work, ec);
  if (ec) return IoError("cannot create " + work);
  const std::string log = work + "/ffmpeg.log";
  // work/ goes however the run ends, unless it is to be kept.
  struct RemoveWork {
    std::string dir;
    ~RemoveWork() {
      std::error_code e;
      if (!dir.empty()) std::filesystem::remove_all(dir, e);
    }
  } remove_work{config.keep_streams ? std::string() : work};
  Progress progress{&config};
  // Jobs: per clip the source, knotcast's points, the baseline and each
  // codec's points, guessed at 12 until some codecs have run.
  double points_per_codec = 12;
  int codecs_run = 0, codec_points = 0;
  auto estimate = [&](size_t clip, size_t codec) {
    const int per_clip = int(config.kbps.size()) + 2;
    const double per_codec_clip = double(config.codecs.size()) * points_per_codec;
    progress.total = progress.done + int((config.codecs.size() - codec) * points_per_codec +
                                         (config.inputs.size() - clip - 1) * (per_clip + per_codec_clip));
  };
  progress.total = int(config.inputs.size() * (config.kbps.size() + 2 + config.codecs.size() * points_per_codec));

  std::vector<ClipResult> clips;
  for (size_t n = 0; n < config.inputs.size(); ++n) {
    const std::string& input = config.inputs[n];
    ClipResult clip;
    clip.input = input;
    uint32_t fps_num = 30, fps_den = 1;
    // One source for every codec: the frames as knotcast reads them, in y4m,
    // cropped to even sizes (what 4:2:0 encoders take).
    const std::string src = work + "/source" + std::to_string(n) + ".y4m";
    progress.Say(Base(input) + ": reading");
    std::string readable = input;
    if (input == kSyntheticInput) {
      // A textured scene moving by a known smooth deformation (demo/synthetic_clip.h), 10 s at 30 fps.
      ClipConfig sc;
      sc.width = 320, sc.height = 240, sc.frames = 300;
      readable = work + "/synthetic.y4m";
      KNOTCAST_RETURN_IF_ERROR(SyntheticClip(sc).WriteVideo(readable));
    }
    {
      auto info = CopyToY4m(readable, src, config.max_frames, true);
      if (!info.ok()) return info.status();
      clip.width = info->width, clip.height = info->height, clip.frames = info->frames;
      fps_num = info->fps_num, fps_den = info->fps_den;
      clip.duration_s = info->duration_s();
    }
    ++progress.done;
    clip.face = config.roi;
    clip.knotcast.codec = "knotcast";
    for (double kbps : config.kbps) {
      char what[64];
      std::snprintf(what, sizeof what, "%g kbit/s", kbps);
      progress.Say(Base(input) + ": knotcast " + what);
      EncodeOptions o = config.knotcast;
      o.kbps = kbps;
      o.quiet = true;
      const std::string kc = work + "/knotcast.kc", dec = work + "/knotcast.y4m";
      const auto t0 = Clock::now();
      auto st = EncodeFile(src, kc, o);
      if (!st.ok()) return Status(st.status().code(), input + ": " + st.status().message());
      const double seconds = Since(t0);
      auto ds = DecodeFile(kc, dec);
      if (!ds.ok()) return ds.status();
      if (clip.face.whole() && st->face.width > 0)
        clip.face = Region{st->face.x, st->face.y, st->face.width & ~1, st->face.height & ~1};
      RatePoint p;
      p.setting = what;
      p.kbps = st->kbps();
      p.seconds = seconds;
      auto m = MeasurePoint(src, dec, clip.face, p);
      if (!m.ok()) return m.status();
      clip.knotcast.points.push_back(m.value());
      ++progress.done;
    }
    std::sort(clip.knotcast.points.begin(), clip.knotcast.points.end(),
              [](const RatePoint& a, const RatePoint& b) { return a.kbps < b.kbps; });
    {  // the baseline: the first frame held
      progress.Say(Base(input) + ": frozen first frame");
      const std::string frozen = work + "/frozen.y4m";
      auto in = VideoSource::Open(src);
      if (!in.ok()) return in.status();
      auto out = VideoSink::Create(frozen, clip.width, clip.height, in.value()->fps_num(), in.value()->fps_den());
      if (!out.ok()) return out.status();
      cv::Mat first, f;
      while (in.value()->Read(&f)) {
        if (first.empty()) first = f.clone();
        KNOTCAST_RETURN_IF_ERROR(out.value()->Write(first));
      }
      KNOTCAST_RETURN_IF_ERROR(out.value()->Close());
      auto full = Measure(src, frozen, {});
      if (!full.ok()) return full.status();
      clip.frozen_full = full.value();
      if (!clip.face.whole()) {
        auto f2 = Measure(src, frozen, clip.face);
        if (!f2.ok()) return f2.status();
        clip.frozen_face = f2.value();
      }
      ++progress.done;
    }
    for (size_t codec_index = 0; codec_index < config.codecs.size(); ++codec_index) {
      const ClassicalCodec codec = config.codecs[codec_index];
      estimate(n, codec_index);
      CodecCurve plain, any;
      plain.codec = CodecName(codec);
      any.codec = plain.codec + " any size/rate";
      const CodecLadder ladder = LadderOf(codec);
      const std::string stream = work + "/" + plain.codec + "." + Extension(codec);
      double knotcast_low = 1e300, knotcast_high = 0;
      for (const RatePoint& p : clip.knotcast.points)
        knotcast_low = std::min(knotcast_low, p.kbps), knotcast_high = std::max(knotcast_high, p.kbps);
      for (const Variant& v : kVariants) {
        const int w = (clip.width / v.size) & ~1, h = (clip.height / v.size) & ~1;
        if (v.size > 1 && std::min(w, h) < 32) continue;
        if (v.size > 1 || v.step > 1) {
          // Only where the full ladder cannot come down to knotcast's rates.
          if (plain.points.empty() || plain.points.front().kbps <= knotcast_low) break;
        }
        // The variant's source: smaller, fewer frames, at the lower frame rate.
        std::string variant_src = src;
        if (v.size > 1 || v.step > 1) {
          variant_src = work + "/variant.y4m";
          char vf[256];
          std::snprintf(vf, sizeof vf, "select='not(mod(n,%d))',setpts=N/(%u/%u*TB),scale=%d:%d:flags=area",
                        v.step, fps_num, fps_den * v.step, w, h);
          KNOTCAST_RETURN_IF_ERROR(RunLogged("ffmpeg -nostdin -hide_banner -v error -y -i " + ShellQuote(src) +
                                                 " -vf " + ShellQuote(vf) + " -r " + std::to_string(fps_num) + "/" +
                                                 std::to_string(fps_den * v.step) + " -pix_fmt yuv420p " +
                                                 ShellQuote(variant_src),
                                             log, "making a smaller source"));
        }
        int points = 0;
        for (int crf = ladder.worst; crf >= ladder.best && points < config.max_codec_points; crf -= ladder.step) {
          progress.Say(Base(input) + ": " + plain.codec + " crf " + std::to_string(crf) + v.Name());
          const auto t0 = Clock::now();
          KNOTCAST_RETURN_IF_ERROR(RunLogged("ffmpeg -nostdin -hide_banner -v error -y -i " + ShellQuote(variant_src) +
                                                 " " + EncoderArgs(codec, crf) + " " + ShellQuote(stream),
                                             log, plain.codec + " encoding"));
          RatePoint p;
          p.setting = "crf " + std::to_string(crf) + v.Name();
          p.seconds = Since(t0);
          auto bytes = PayloadBytes(stream, codec);
          if (!bytes.ok()) return bytes.status();
          p.kbps = bytes.value() * 8.0 / clip.duration_s / 1000.0;
          // Measured at the clip's size and frame count: upscaled, each frame held for `step`.
          std::string shown = stream;
          if (v.size > 1 || v.step > 1) {
            shown = work + "/shown.y4m";
            char vf[256];
            std::snprintf(vf, sizeof vf, "setpts=N*%d/(%u/%u*TB),scale=%d:%d:flags=bicubic,fps=%u/%u,tpad=stop_mode=clone:stop=%d",
                          v.step, fps_num, fps_den, clip.width, clip.height, fps_num, fps_den, v.step);
            KNOTCAST_RETURN_IF_ERROR(RunLogged("ffmpeg -nostdin -hide_banner -v error -y -i " + ShellQuote(stream) +
                                                   " -vf " + ShellQuote(vf) + " -frames:v " +
                                                   std::to_string(clip.frames) + " -pix_fmt yuv420p " +
                                                   ShellQuote(shown),
                                               log, "restoring a smaller stream"));
          }
          auto m = MeasurePoint(src, shown, clip.face, p);
          if (!m.ok()) return m.status();
          ++points;
          ++progress.done;
          any.points.push_back(m.value());
          if (v.size == 1 && v.step == 1) {
            plain.points.push_back(m.value());
            if (Covers(plain, clip.knotcast, !clip.face.whole())) break;
          } else if (m->kbps >= 1.2 * knotcast_high) {
            break;
          }
        }
      }
      std::sort(any.points.begin(), any.points.end(), [](const RatePoint& a, const RatePoint& b) { return a.kbps < b.kbps; });
      ++codecs_run, codec_points += int(any.points.size());
      points_per_codec = double(codec_points) / codecs_run;
      clip.classical.push_back(plain);
      if (any.points.size() > plain.points.size()) clip.classical_any_size.push_back(any);
    }
    clips.push_back(clip);
    // The report so far, so that a long run leaves something to read.
    std::string json = "{\"suite\": \"rate-quality\", \"clips\": [\n";
    for (size_t i = 0; i < clips.size(); ++i) json += (i ? ",\n" : "") + clips[i].Json().str();
    json += "\n]}\n";
    KNOTCAST_RETURN_IF_ERROR(WriteTextFile(config.out_dir + "/report.json", json));
    KNOTCAST_RETURN_IF_ERROR(WriteTextFile(config.out_dir + "/report.md", MarkdownReport(clips)));
    KNOTCAST_RETURN_IF_ERROR(WritePlot(config.out_dir + "/rd.png", Panels(clips), 2));
  }
  return clips;
}

Result<std::vector<ScalingRow>> RunScaling(const ScalingConfig& config) {
  if (config.sizes.empty()) return InvalidArgument("bench: no sizes");
  if (!(config.kbps > 0 && config.kbps <= 10000)) return InvalidArgument("bench: the rate must be in (0, 10000] kbit/s");
  std::error_code ec;
  std::filesystem::create_directories(config.out_dir + "/scratch", ec);
  if (ec) return IoError("cannot create " + config.out_dir);
  const std::string log = config.out_dir + "/scratch/ffmpeg.log";
  // The clip once, as knotcast reads it.
  const std::string src = config.out_dir + "/scratch/clip.y4m";
  {
    auto info = CopyToY4m(config.input, src, config.max_frames, false);
    if (!info.ok()) return info.status();
  }
  std::vector<ScalingRow> rows;
  std::string md = "# knotcast resolution scaling\n\n" + Base(config.input) +
                   " scaled and centre-cropped to each size (Lanczos); knotcast at " + Number(config.kbps) +
                   " kbit/s; x264 veryslow/tune ssim at the same full-frame SSIM.\n\n"
                   "| size | knotcast kbit/s | SSIM | x264 kbit/s, same size | x264 kbit/s, any size/rate | x264 floor kbit/s |\n"
                   "|---|---|---|---|---|---|\n";
  std::string json = "{\"suite\": \"scaling\", \"input\": " + JsonObject::Quote(config.input) + ", \"rows\": [\n";
  PlotPanel panel;
  panel.title = Base(config.input) + ": bitrate for knotcast's SSIM at each size";
  panel.x_label = "picture size, megapixels (log scale)";
  panel.y_label = "kbit/s";
  panel.legend_top_left = true;
  PlotSeries k_series{"knotcast", {}}, x_series{"x264 same size", {}}, a_series{"x264 any size/rate", {}};
  for (const auto& [w, h] : config.sizes) {
    if (w < 64 || h < 64 || w > 4096 || h > 4096) return InvalidArgument("bench: sizes must be 64..4096 on a side");
    const std::string name = std::to_string(w) + "x" + std::to_string(h);
    const std::string scaled = config.out_dir + "/scratch/" + name + ".y4m";
    if (config.progress) config.progress("scaling to " + name);
    KNOTCAST_RETURN_IF_ERROR(RunLogged("ffmpeg -nostdin -hide_banner -v error -y -i " + ShellQuote(src) + " -vf " +
                                           ShellQuote("scale=" + std::to_string(w) + ":" + std::to_string(h) +
                                                      ":force_original_aspect_ratio=increase:flags=lanczos,crop=" +
                                                      std::to_string(w) + ":" + std::to_string(h)) +
                                           " -pix_fmt yuv420p " + ShellQuote(scaled),
                                       log, "scaling"));
    RateQualityConfig rq;
    rq.inputs = {scaled};
    rq.out_dir = config.out_dir + "/" + name;
    rq.codecs = {ClassicalCodec::kX264};
    rq.kbps = {config.kbps};
    rq.knotcast = config.knotcast;
    rq.progress = config.progress;
    auto r = RunRateQuality(rq);
    if (!r.ok()) return r.status();
    const ClipResult& c = r->front();
    ScalingRow row;
    row.width = w, row.height = h;
    row.knotcast = c.knotcast.points.front();
    if (!c.classical.empty() && !c.classical.front().points.empty()) {
      row.x264_kbps = RateAtQuality(c.classical.front().Curve(false, false), row.knotcast.full.ssim);
      row.x264_floor_kbps = c.classical.front().points.front().kbps;
    }
    const CodecCurve& any = c.classical_any_size.empty() ? c.classical.front() : c.classical_any_size.front();
    row.x264_any_size_kbps = RateAtQuality(any.Curve(false, false), row.knotcast.full.ssim);
    rows.push_back(row);
    char b[512];
    std::snprintf(b, sizeof b, "| %s | %.2f | %.4f | %s | %s | %.2f |\n", name.c_str(), row.knotcast.kbps,
                  row.knotcast.full.ssim, Cell(row.x264_kbps, "%.2f").c_str(), Cell(row.x264_any_size_kbps, "%.2f").c_str(),
                  row.x264_floor_kbps);
    md += b;
    JsonObject j;
    j.Add("width", double(w)).Add("height", double(h)).Add("knotcast_kbps", row.knotcast.kbps);
    j.Add("knotcast_ssim", row.knotcast.full.ssim).Add("x264_kbps", JsonNumber(row.x264_kbps));
    j.Add("x264_any_size_kbps", JsonNumber(row.x264_any_size_kbps)).Add("x264_floor_kbps", row.x264_floor_kbps);
    json += (rows.size() > 1 ? ",\n" : "") + j.str();
    const double mp = w * double(h) / 1e6;
    k_series.points.push_back({mp, row.knotcast.kbps});
    if (row.x264_kbps.ok()) x_series.points.push_back({mp, row.x264_kbps.value()});
    if (row.x264_any_size_kbps.ok()) a_series.points.push_back({mp, row.x264_any_size_kbps.value()});
  }
  md += "\nx264 at its own size cannot go below its floor (CRF 51); where knotcast's SSIM is under what the floor "
        "gives, the same-size figure is n/a and the floor is the least it would need.\n";
  json += "\n]}\n";
  panel.series = {k_series, x_series, a_series};
  KNOTCAST_RETURN_IF_ERROR(WriteTextFile(config.out_dir + "/scaling.json", json));
  KNOTCAST_RETURN_IF_ERROR(WriteTextFile(config.out_dir + "/scaling.md", md));
  KNOTCAST_RETURN_IF_ERROR(WritePlot(config.out_dir + "/scaling.png", {panel}, 1));
  std::filesystem::remove_all(config.out_dir + "/scratch", ec);
  return rows;
}

}  // namespace knotcast::demo
