// knotcast_keyframe_codecs: what a keyframe picture costs in WebP and in AV1
// (the two still-image codecs of codec/src/still_image.h), at equal SSIM.
//
//   build/bin/knotcast_keyframe_codecs [--every N] [--jxl] [--json] INPUT...
//
// Every Nth frame (default 50) of each INPUT is coded by both codecs over a
// ladder of qualities, exactly as the encoder codes a view (same settings,
// full size); SSIM is FFmpeg's "All" on yuv420p against the frame. For each
// WebP point the bytes AV1 needs for the same SSIM are interpolated (log
// bytes, straight lines between AV1's points, inside AV1's range only), and
// the saving 1 - AV1 / WebP is reported by SSIM band, with the median encode
// time of one picture per codec.
//
// --jxl also codes each picture as JPEG XL with Debian's libjxl-tools (cjxl
// at effort 7 over a ladder of distances, djxl back to PNG): a candidate
// keyframe codec, measured, not built in. It reports the bytes JPEG XL saves
// against AV1 at equal SSIM the same way (negative: it needs more).
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "json.h"
#include "quality.h"
#include "still_image.h"
#include "video_io.h"

namespace {

using knotcast::Image;
using knotcast::StillCodec;

struct Point {
  double bytes, ssim;
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

// Bytes `ladder` needs for `ssim`, or < 0 outside its range.
double BytesAt(std::vector<Point> ladder, double ssim) {
  std::sort(ladder.begin(), ladder.end(), [](const Point& a, const Point& b) { return a.ssim < b.ssim; });
  for (size_t i = 1; i < ladder.size(); ++i) {
    const Point &a = ladder[i - 1], &b = ladder[i];
    if (ssim < a.ssim || ssim > b.ssim || b.ssim <= a.ssim) continue;
    const double t = (ssim - a.ssim) / (b.ssim - a.ssim);
    return std::exp(std::log(a.bytes) + t * (std::log(b.bytes) - std::log(a.bytes)));
  }
  return -1;
}

int Fail(const std::string& m) {
  std::fprintf(stderr, "knotcast_keyframe_codecs: %s\n", m.c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  int every = 50;
  bool json = false, jxl = false;
  std::vector<std::string> inputs;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--every" && i + 1 < argc) {
      char* end = nullptr;
      const long v = std::strtol(argv[++i], &end, 10);
      if (!end || *end || v < 1 || v > 100000) return Fail("--every must be 1..100000");
      every = int(v);
    } else if (a == "--json") {
      json = true;
    } else if (a == "--jxl") {
      jxl = true;
    } else if (a == "--help" || a == "-h") {
      std::printf("usage: knotcast_keyframe_codecs [--every N] [--jxl] [--json] INPUT...\n");
      return 0;
    } else if (!a.empty() && a[0] == '-') {
      return Fail("unknown option " + a);
    } else {
      inputs.push_back(a);
    }
  }
  if (inputs.empty()) return Fail("give at least one INPUT video");
  if (jxl && std::system("command -v cjxl >/dev/null && command -v djxl >/dev/null") != 0)
    return Fail("--jxl needs cjxl and djxl (Debian package libjxl-tools)");
  char dir_template[] = "/tmp/knotcast_stills_XXXXXX";
  if (!mkdtemp(dir_template)) return Fail("cannot make a temporary directory");
  const std::string dir = dir_template;
  const std::string ref_png = dir + "/ref.png", out_png = dir + "/out.png", jxl_file = dir + "/out.jxl";
  const double jxl_distance[] = {1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0};
  std::vector<double> jxl_savings, jxl_ms;

  const int webp_q[] = {1, 5, 10, 20, 30, 45, 60, 75, 90};
  const int av1_q[] = {1, 10, 20, 30, 40, 50, 60, 70, 80, 90};
  struct Band {
    const char* name;
    double lo, hi;
    std::vector<double> savings;
  } bands[] = {{"ssim<0.93", 0, 0.93, {}}, {"0.93-0.96", 0.93, 0.96, {}}, {"ssim>=0.96", 0.96, 1.01, {}}};
  std::vector<double> all_savings, webp_ms, av1_ms;
  std::vector<knotcast::demo::JsonObject> rows;
  int pictures = 0;
  std::string error;
  for (const std::string& input : inputs) {
    auto src = knotcast::demo::VideoSource::Open(input);
    if (!src.ok()) {
      error = src.status().message();
      break;
    }
    cv::Mat frame;
    for (int n = 0; error.empty() && (*src)->Read(&frame); ++n) {
      if (n % every != 0) continue;
      if (frame.type() != CV_8UC3) {
        error = input + ": not an 8-bit colour video";
        break;
      }
      Image pic(frame.cols, frame.rows);
      for (int y = 0; y < frame.rows; ++y) std::copy(frame.ptr(y), frame.ptr(y) + 3 * frame.cols, pic.row(y));
      if (!cv::imwrite(ref_png, frame)) {
        error = "cannot write " + ref_png;
        break;
      }
      std::vector<Point> ladders[2];
      for (StillCodec codec : {StillCodec::kWebP, StillCodec::kAv1}) {
        const int c = int(codec);
        const int* qs = c == 0 ? webp_q : av1_q;
        const size_t count = c == 0 ? std::size(webp_q) : std::size(av1_q);
        for (size_t k = 0; k < count && error.empty(); ++k) {
          const auto t0 = std::chrono::steady_clock::now();
          auto bytes = knotcast::EncodeStill(pic, qs[k], codec);
          const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
          if (!bytes.ok()) {
            error = bytes.status().message();
            break;
          }
          (c == 0 ? webp_ms : av1_ms).push_back(ms);
          auto back = knotcast::DecodeStill(bytes.value(), uint32_t(c), pic.width, pic.height);
          if (!back.ok()) {
            error = back.status().message();
            break;
          }
          const cv::Mat m(back->height, back->width, CV_8UC3, back->pixels.data());
          if (!cv::imwrite(out_png, m)) {
            error = "cannot write " + out_png;
            break;
          }
          auto q = knotcast::demo::MeasureQuality(ref_png, out_png);
          if (!q.ok()) {
            error = q.status().message();
            break;
          }
          ladders[c].push_back(Point{double(bytes->size()), q->ssim});
        }
      }
      std::vector<Point> jxl_ladder;
      for (size_t k = 0; jxl && error.empty() && k < std::size(jxl_distance); ++k) {
        char cmd[1024];
        std::snprintf(cmd, sizeof cmd, "cjxl -d %.2f -e 7 --num_threads=1 '%s' '%s' >/dev/null 2>&1", jxl_distance[k], ref_png.c_str(),
                      jxl_file.c_str());
        const auto t0 = std::chrono::steady_clock::now();
        const int rc = std::system(cmd);
        jxl_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
        std::snprintf(cmd, sizeof cmd, "djxl '%s' '%s' >/dev/null 2>&1", jxl_file.c_str(), out_png.c_str());
        if (rc != 0 || std::system(cmd) != 0) {
          error = "cjxl or djxl failed on " + ref_png;
          break;
        }
        auto q = knotcast::demo::MeasureQuality(ref_png, out_png);
        if (!q.ok()) {
          error = q.status().message();
          break;
        }
        std::error_code ec;
        const auto size = std::filesystem::file_size(jxl_file, ec);
        if (ec) {
          error = "cannot read " + jxl_file;
          break;
        }
        jxl_ladder.push_back(Point{double(size), q->ssim});
      }
      for (const Point& a : ladders[1]) {
        const double j = BytesAt(jxl_ladder, a.ssim);
        if (j > 0) jxl_savings.push_back(1.0 - j / a.bytes);
      }
      if (!error.empty()) break;
      ++pictures;
      for (const Point& w : ladders[0]) {
        const double a = BytesAt(ladders[1], w.ssim);
        if (a <= 0) continue;
        const double saving = 1.0 - a / w.bytes;
        all_savings.push_back(saving);
        for (Band& b : bands)
          if (w.ssim >= b.lo && w.ssim < b.hi) b.savings.push_back(saving);
        knotcast::demo::JsonObject r;
        r.Add("input", input).Add("frame", n).Add("ssim", w.ssim).Add("webp_bytes", w.bytes).Add("av1_bytes", a);
        rows.push_back(r);
      }
      if (!json) std::fprintf(stderr, "%s frame %d: %dx%d coded\n", input.c_str(), n, pic.width, pic.height);
    }
  }
  std::remove(ref_png.c_str());
  std::remove(out_png.c_str());
  std::remove(jxl_file.c_str());
  rmdir(dir.c_str());
  if (!error.empty()) return Fail(error);
  if (json) {
    knotcast::demo::JsonObject j;
    j.Add("pictures", pictures).Add("median_saving", Median(all_savings)).Add("webp_ms", Median(webp_ms))
        .Add("av1_ms", Median(av1_ms));
    for (const Band& b : bands) j.Add(std::string("median_saving_") + b.name, Median(b.savings));
    if (jxl) j.Add("jxl_saving_vs_av1", Median(jxl_savings)).Add("jxl_points", double(jxl_savings.size())).Add("jxl_ms", Median(jxl_ms));
    j.Add("points", rows);
    std::printf("%s\n", j.str().c_str());
  } else {
    std::printf("%d pictures; AV1 bytes saved against WebP at equal SSIM (median over %zu WebP points): %.1f %%\n",
                pictures, all_savings.size(), 100 * Median(all_savings));
    for (const Band& b : bands)
      std::printf("  %-11s %3zu points  median saving %.1f %%\n", b.name, b.savings.size(), 100 * Median(b.savings));
    std::printf("  encode time of one picture (median): WebP %.1f ms, AV1 %.1f ms\n", Median(webp_ms), Median(av1_ms));
    if (jxl)
      std::printf("JPEG XL bytes saved against AV1 at equal SSIM (median over %zu AV1 points in its range): %.1f %%; "
                  "cjxl %.1f ms a picture (a process, file I/O included)\n",
                  jxl_savings.size(), 100 * Median(jxl_savings), Median(jxl_ms));
  }
  return 0;
}
