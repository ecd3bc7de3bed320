#include "speed_suite.h"

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <vector>

#include "quality.h"
#include "video_io.h"

namespace knotcast::demo {
namespace {

using Clock = std::chrono::steady_clock;

// Runs `cmd` through /bin/sh with its output to `log`; its wall time in seconds.
Result<double> TimeCommand(const std::string& cmd, const std::string& log) {
  const auto t0 = Clock::now();
  const int rc = std::system((cmd + " >> " + ShellQuote(log) + " 2>&1").c_str());
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  if (rc != 0) return IoError("'" + cmd.substr(0, 60) + "...' failed (see " + log + ")");
  return s;
}

// The median wall time of `repeats` runs.
Result<double> MedianTime(const std::string& cmd, const std::string& log, int repeats) {
  std::vector<double> t;
  for (int i = 0; i < std::max(1, repeats); ++i) {
    auto s = TimeCommand(cmd, log);
    if (!s.ok()) return s.status();
    t.push_back(s.value());
  }
  std::sort(t.begin(), t.end());
  return t[t.size() / 2];
}

Result<std::string> Capture(const std::string& cmd) {
  std::FILE* p = popen(cmd.c_str(), "r");
  if (!p) return IoError("cannot run " + cmd);
  std::string out;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) out.append(buf.data(), n);
  if (pclose(p) != 0) return IoError("'" + cmd.substr(0, 60) + "...' failed");
  return out;
}

}  // namespace

std::string SpeedResult::Json() const {
  JsonObject j;
  j.Add("suite", "speed").Add("frames", double(frames)).Add("width", double(width)).Add("height", double(height));
  j.Add("threads", 1.0);
  j.Add("knotcast_encode_fps", knotcast_encode_fps).Add("knotcast_decode_fps", knotcast_decode_fps);
  j.Add("x264_ultrafast_encode_fps", x264_encode_fps).Add("h264_decode_fps", h264_decode_fps);
  j.Add("encode_ratio_vs_x264_ultrafast", encode_ratio()).Add("decode_ratio_vs_h264", decode_ratio());
  j.Add("encode_goal", kEncodeGoal).Add("decode_goal", kDecodeGoal);
  j.Add("encode_goal_met", encode_ratio() >= kEncodeGoal ? "yes" : "no");
  j.Add("decode_goal_met", decode_ratio() >= kDecodeGoal ? "yes" : "no");
  j.Add("knotcast_kbps", knotcast_kbps).Add("x264_kbps", x264_kbps);
  std::string s = j.str();
  s.pop_back();
  s += ", \"google_benchmark\": " + (benchmark_json.empty() ? std::string("null") : benchmark_json);
  if (!benchmark_note.empty()) s += ", \"google_benchmark_note\": " + JsonObject::Quote(benchmark_note);
  return s + "}";
}

Result<SpeedResult> RunSpeed(const SpeedConfig& c) {
  SpeedResult r;
  std::error_code ec;
  std::filesystem::create_directories(c.work_dir, ec);
  if (ec) return IoError("cannot create " + c.work_dir);
  const std::string log = c.work_dir + "/speed.log", src = c.work_dir + "/clip.y4m";
  auto info = CopyToY4m(c.input, src, c.max_frames, true);
  if (!info.ok()) return info.status();
  r.width = info->width, r.height = info->height, r.frames = info->frames;
  const double duration = info->duration_s();
  const std::string kc = c.work_dir + "/k.kc", kdec = c.work_dir + "/k.y4m", x = c.work_dir + "/x.264",
                    xdec = c.work_dir + "/x.y4m";
  char rate[32];
  std::snprintf(rate, sizeof rate, "%g", c.kbps);
  auto say = [&](const std::string& s) {
    if (c.progress) c.progress(s);
  };
  say("knotcast encode");
  auto ke = MedianTime(ShellQuote(c.knotcast_program) + " encode " + ShellQuote(src) + " -o " + ShellQuote(kc) +
                           " --kbps " + rate,
                       log, c.repeats);
  if (!ke.ok()) return ke.status();
  say("knotcast decode");
  auto kd = MedianTime(ShellQuote(c.knotcast_program) + " decode " + ShellQuote(kc) + " -o " + ShellQuote(kdec), log,
                       c.repeats);
  if (!kd.ok()) return kd.status();
  say("x264 ultrafast encode");
  auto xe = MedianTime("ffmpeg -nostdin -hide_banner -v error -y -threads 1 -i " + ShellQuote(src) +
                           " -c:v libx264 -preset ultrafast -tune zerolatency -crf " + std::to_string(c.x264_crf) +
                           " -threads 1 -f h264 " + ShellQuote(x),
                       log, c.repeats);
  if (!xe.ok()) return xe.status();
  say("H.264 decode");
  auto xd = MedianTime("ffmpeg -nostdin -hide_banner -v error -y -threads 1 -i " + ShellQuote(x) + " -pix_fmt yuv420p " +
                           ShellQuote(xdec),
                       log, c.repeats);
  if (!xd.ok()) return xd.status();
  r.knotcast_encode_fps = r.frames / ke.value();
  r.knotcast_decode_fps = r.frames / kd.value();
  r.x264_encode_fps = r.frames / xe.value();
  r.h264_decode_fps = r.frames / xd.value();
  r.knotcast_kbps = std::filesystem::file_size(kc, ec) * 8.0 / duration / 1000.0;
  r.x264_kbps = std::filesystem::file_size(x, ec) * 8.0 / duration / 1000.0;
  if (c.benchmark_program.empty() || access(c.benchmark_program.c_str(), X_OK) != 0) {
    r.benchmark_note = "knotcast_bench not found beside the program (build with KNOTCAST_BUILD_BENCH)";
  } else {
    say("knotcast_bench (Google Benchmark)");
    // Run from its own folder, so that the context it reports names the
    // program and not where this machine keeps it.
    const std::filesystem::path program(c.benchmark_program);
    auto out = Capture("cd " + ShellQuote(program.parent_path().string()) + " && ./" +
                       ShellQuote(program.filename().string()) + " --benchmark_format=json 2>/dev/null");
    if (out.ok()) r.benchmark_json = out.value();
    else r.benchmark_note = out.status().message();
    while (!r.benchmark_json.empty() && std::isspace(static_cast<unsigned char>(r.benchmark_json.back())))
      r.benchmark_json.pop_back();
  }
  std::filesystem::remove_all(c.work_dir, ec);
  return r;
}

}  // namespace knotcast::demo
