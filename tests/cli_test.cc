// The `knotcast` program, run as a user runs it: real files in a temporary
// directory, the process forked and exec'd with a deadline, its exit status,
// stderr and leftover files checked.
#include <arpa/inet.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>
#include <regex>
#include <thread>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "knot_coding.h"
#include "knotcast.pb.h"
#include "knotcast/container.h"
#include "knotcast/stream.h"
#include "synthetic_clip.h"

#ifndef KNOTCAST_BIN
#error "KNOTCAST_BIN must name the knotcast program"
#endif

namespace knotcast {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

struct RunResult {
  bool timed_out = false;
  bool signaled = false;
  int signal = 0;
  int code = -1;  // exit status when it exited
  std::string out, err;
  double seconds = 0;
};

std::string ReadText(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

std::vector<uint8_t> ReadBytes(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(f), {});
}

void WriteBytes(const fs::path& p, const std::vector<uint8_t>& d) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(d.data()), std::streamsize(d.size()));
}

// Megamind.avi's woman (frame 40) as woman.png and 40 frames of its man
// (210-249) as man.y4m.
void WriteFaces(const fs::path& woman, const fs::path& man) {
  const std::string data = "/usr/share/doc/opencv-doc/examples/data/Megamind.avi";
  cv::VideoCapture cap(data);
  ASSERT_TRUE(cap.isOpened());
  cv::Mat f;
  for (int i = 0; i <= 40; ++i) cap.read(f);
  ASSERT_TRUE(cv::imwrite(woman.string(), f));
  ASSERT_EQ(std::system(("ffmpeg -nostdin -v error -y -i " + data +
                         " -vf \"select='between(n,210,249)'\" -vsync 0 -pix_fmt yuv420p " + man.string())
                            .c_str()),
            0);
}

std::string Describe(const RunResult& r) {
  std::string s = r.timed_out ? "timed out" : r.signaled ? "killed by signal " + std::to_string(r.signal)
                                                           : "exit " + std::to_string(r.code);
  return s + "; stderr: [" + r.err + "]";
}

class CliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/knotcast_cli_XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    dir_ = tmpl;
  }
  void TearDown() override {
    if (!HasFailure()) fs::remove_all(dir_);
    else std::printf("files kept in %s\n", dir_.c_str());
  }
  fs::path P(const std::string& name) const { return dir_ / name; }

  // Runs knotcast with `args` in the temporary directory; kills it (by its
  // pid) after `timeout_s` seconds.
  // `tag` keeps the output files of runs that overlap apart; `stdin_path`
  // is fed to its standard input.
  RunResult Knotcast(const std::vector<std::string>& args, int timeout_s = 60, const std::string& tag = "",
                     const fs::path& stdin_path = {}) {
    const auto t0 = Clock::now();
    return Wait(Start(KNOTCAST_BIN, args, tag, stdin_path), t0, timeout_s, tag);
  }

  // Starts `program` with `args` in the temporary directory, its output to
  // files named by `tag`; Wait() collects it.
  pid_t Start(const std::string& program, const std::vector<std::string>& args, const std::string& tag = "",
              const fs::path& stdin_path = {}) {
    const fs::path out = P(".stdout" + tag), err = P(".stderr" + tag);
    const pid_t pid = fork();
    if (pid == 0) {
      const int o = open(out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      const int e = open(err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (o < 0 || e < 0 || chdir(dir_.c_str()) != 0) _exit(127);
      dup2(o, 1);
      dup2(e, 2);
      if (!stdin_path.empty()) {
        const int i = open(stdin_path.c_str(), O_RDONLY);
        if (i < 0) _exit(127);
        dup2(i, 0);
      }
      std::vector<char*> argv;
      std::string bin = program;
      argv.push_back(bin.data());
      std::vector<std::string> copy = args;
      for (std::string& a : copy) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(bin.c_str(), argv.data());
      _exit(127);
    }
    EXPECT_GT(pid, 0);
    return pid;
  }

  // Waits for `pid` (started at `t0`); kills it after `timeout_s` seconds.
  RunResult Wait(pid_t pid, Clock::time_point t0, int timeout_s = 60, const std::string& tag = "") {
    RunResult r;
    const fs::path out = P(".stdout" + tag), err = P(".stderr" + tag);
    int status = 0;
    for (;;) {
      const pid_t w = waitpid(pid, &status, WNOHANG);
      if (w == pid) break;
      if (Clock::now() - t0 > std::chrono::seconds(timeout_s)) {
        kill(pid, SIGKILL);
        waitpid(pid, &status, 0);
        r.timed_out = true;
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    r.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    if (!r.timed_out) {
      r.signaled = WIFSIGNALED(status);
      if (r.signaled) r.signal = WTERMSIG(status);
      if (WIFEXITED(status)) r.code = WEXITSTATUS(status);
    }
    r.out = ReadText(out);
    r.err = ReadText(err);
    fs::remove(out);
    fs::remove(err);
    return r;
  }

  // No half-written file: neither the output nor a temporary beside it.
  void ExpectNoOutput(const fs::path& output) {
    EXPECT_FALSE(fs::exists(output)) << output << " was left behind";
    for (const auto& e : fs::directory_iterator(dir_)) {
      const std::string name = e.path().filename().string();
      EXPECT_EQ(name.find(".part"), std::string::npos) << "temporary file " << name << " was left behind";
    }
  }

  // Bad input: a clean refusal with one line on stderr and nothing written.
  void ExpectCleanFailure(const RunResult& r, const fs::path& output, const std::string& what) {
    SCOPED_TRACE(what);
    EXPECT_FALSE(r.timed_out) << Describe(r);
    EXPECT_FALSE(r.signaled) << Describe(r);
    EXPECT_NE(r.code, 0) << Describe(r);
    EXPECT_EQ(r.err.rfind("knotcast:", 0), 0u) << Describe(r);
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << "exactly one line on stderr: " << Describe(r);
    EXPECT_TRUE(!r.err.empty() && r.err.back() == '\n') << Describe(r);
    ExpectNoOutput(output);
  }

  // A synthetic clip as y4m; returns its path.
  fs::path WriteClip(const std::string& name, int frames, uint32_t fps_num = 30, uint32_t fps_den = 1, int w = 240,
                     int h = 176) {
    demo::ClipConfig c;
    c.frames = frames;
    c.fps_num = fps_num;
    c.fps_den = fps_den;
    c.width = w;
    c.height = h;
    const demo::SyntheticClip clip(c);
    const fs::path p = P(name);
    const Status st = clip.WriteVideo(p.string());
    EXPECT_TRUE(st.ok()) << st.message();
    return p;
  }

  // FFmpeg makes `name` (4:2:0 y4m) from `input` (its input options) with
  // `options` (filters, frame counts; may be empty).
  bool FfmpegClip(const std::string& input, const std::string& options, const std::string& name) {
    const std::string cmd = "ffmpeg -nostdin -v error -y " + input + " " + options + " -pix_fmt yuv420p " + P(name).string();
    return std::system(cmd.c_str()) == 0;
  }
  // FFmpeg's testsrc2 (moving boxes, a colour wheel, a counter) at 240x176
  // and 30 fps, `seconds` long.
  bool WriteTestsrc2(const std::string& name, int seconds, const std::string& options) {
    return FfmpegClip("-f lavfi -i testsrc2=size=240x176:rate=30 -t " + std::to_string(seconds), options, name);
  }

  // A short clip encoded to .kc (fixed quality, so the keyframe is a good size).
  fs::path EncodedClip(int frames = 20) {
    const fs::path src = WriteClip("src.y4m", frames);
    const fs::path kc = P("src.kc");
    const RunResult r = Knotcast({"encode", src.string(), "-o", kc.string(), "--no-face"});
    EXPECT_EQ(r.code, 0) << Describe(r);
    EXPECT_TRUE(fs::exists(kc));
    return kc;
  }

  fs::path dir_;
};

struct Y4m {
  int width = 0, height = 0;
  std::string rate;  // "num:den"
  int frames = 0;
  bool well_formed = false;
};

// Parses a 4:2:0 y4m file and counts its frames, checking every frame's length.
Y4m ParseY4m(const fs::path& p) {
  Y4m y;
  const std::vector<uint8_t> d = ReadBytes(p);
  const auto nl = std::find(d.begin(), d.end(), uint8_t('\n'));
  if (nl == d.end()) return y;
  const std::string header(d.begin(), nl);
  std::smatch m;
  if (!std::regex_search(header, m, std::regex(R"(^YUV4MPEG2 )"))) return y;
  if (std::regex_search(header, m, std::regex(R"( W(\d+))"))) y.width = std::stoi(m[1]);
  if (std::regex_search(header, m, std::regex(R"( H(\d+))"))) y.height = std::stoi(m[1]);
  if (std::regex_search(header, m, std::regex(R"( F(\d+:\d+))"))) y.rate = m[1];
  const size_t frame_bytes = size_t(y.width) * y.height + 2 * (size_t((y.width + 1) / 2) * ((y.height + 1) / 2));
  size_t pos = size_t(nl - d.begin()) + 1;
  while (pos < d.size()) {
    const auto e = std::find(d.begin() + pos, d.end(), uint8_t('\n'));
    if (e == d.end() || std::string(d.begin() + pos, d.begin() + pos + 5) != "FRAME") return y;
    pos = size_t(e - d.begin()) + 1 + frame_bytes;
    if (pos > d.size()) return y;
    ++y.frames;
  }
  y.well_formed = true;
  return y;
}

// The value of "key": NUMBER in a flat JSON object; NaN when missing.
double JsonNumber(const std::string& json, const std::string& key) {
  std::smatch m;
  if (!std::regex_search(json, m, std::regex("\"" + key + "\": *(-?[0-9.eE+-]+)"))) return std::nan("");
  return std::stod(m[1]);
}

// The value of "key": "TEXT" in a flat JSON object; empty when missing.
std::string JsonText(const std::string& json, const std::string& key) {
  std::smatch m;
  return std::regex_search(json, m, std::regex("\"" + key + "\": *\"([^\"]*)\"")) ? m[1].str() : std::string();
}

// Frame `n`'s record in the per-frame list of `--stats`; empty when missing.
std::string FrameStats(const std::string& stats, int n) {
  const size_t at = stats.find("{\"frame\": " + std::to_string(n) + ", ");
  return at == std::string::npos ? std::string() : stats.substr(at, stats.find('}', at) - at);
}

struct Probe {
  int width = 0, height = 0, frames = 0;
  std::string rate;
};

// What ffprobe, an independent reader, sees in a video file.
Probe FfProbe(const fs::path& p) {
  Probe r;
  const std::string cmd = "ffprobe -v error -count_frames -select_streams v:0 -show_entries "
                          "stream=width,height,nb_read_frames,r_frame_rate -of default=noprint_wrappers=1 '" +
                          p.string() + "' 2>/dev/null";
  std::FILE* f = popen(cmd.c_str(), "r");
  if (!f) return r;
  char line[256];
  while (std::fgets(line, sizeof line, f)) {
    std::string s(line);
    if (!s.empty() && s.back() == '\n') s.pop_back();
    const size_t eq = s.find('=');
    if (eq == std::string::npos) continue;
    const std::string k = s.substr(0, eq), v = s.substr(eq + 1);
    if (k == "width") r.width = std::atoi(v.c_str());
    if (k == "height") r.height = std::atoi(v.c_str());
    if (k == "nb_read_frames") r.frames = std::atoi(v.c_str());
    if (k == "r_frame_rate") r.rate = v;
  }
  pclose(f);
  return r;
}

TEST_F(CliTest, EncodeDecodeKeepsFrameCountSizeAndRate) {
  const fs::path src = WriteClip("clip.y4m", 60, 30000, 1001);
  const Y4m in = ParseY4m(src);
  ASSERT_TRUE(in.well_formed);
  ASSERT_EQ(in.frames, 60);
  ASSERT_EQ(in.rate, "30000:1001");
  const RunResult enc = Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--stats", "s.json"});
  ASSERT_EQ(enc.code, 0) << Describe(enc);
  EXPECT_FALSE(enc.signaled);
  ASSERT_TRUE(fs::exists(P("a.kc")));
  const RunResult dec = Knotcast({"decode", "a.kc", "-o", "out.y4m", "--stats", "d.json"});
  ASSERT_EQ(dec.code, 0) << Describe(dec);
  const Y4m out = ParseY4m(P("out.y4m"));
  EXPECT_TRUE(out.well_formed);
  EXPECT_EQ(out.frames, in.frames);
  EXPECT_EQ(out.width, in.width);
  EXPECT_EQ(out.height, in.height);
  EXPECT_EQ(out.rate, in.rate);
  const Probe probe = FfProbe(P("out.y4m"));
  EXPECT_EQ(probe.frames, 60);
  EXPECT_EQ(probe.width, 240);
  EXPECT_EQ(probe.height, 176);
  EXPECT_EQ(probe.rate, "30000/1001");
  ExpectNoOutput(P("nothing"));  // no temporaries beside the outputs

  const std::string s = ReadText(P("s.json"));
  for (const char* key : {"frames", "duration_s", "bytes", "kbps", "keyframes", "keyframe_bytes", "param_bytes",
                          "param_bits_per_frame", "knots", "fps"})
    EXPECT_FALSE(std::isnan(JsonNumber(s, key))) << "stats lack a number \"" << key << "\": " << s.substr(0, 400);
  EXPECT_EQ(JsonNumber(s, "frames"), 60);
  EXPECT_NEAR(JsonNumber(s, "duration_s"), 60 * 1001 / 30000.0, 1e-4);
  const double bytes = JsonNumber(s, "bytes");
  EXPECT_EQ(bytes, double(fs::file_size(P("a.kc")))) << "bytes is the .kc file's size";
  EXPECT_NEAR(JsonNumber(s, "kbps"), bytes * 8 / JsonNumber(s, "duration_s") / 1000, 0.01);
  EXPECT_GE(JsonNumber(s, "keyframes"), 1);
  const double framing =
      bytes - JsonNumber(s, "keyframe_bytes") - JsonNumber(s, "update_bytes") - JsonNumber(s, "param_bytes");
  EXPECT_GT(framing, 4) << "the file is its header plus keyframe, view update and parameter packets";
  EXPECT_LT(framing, 64);
  const double param_frames = 60 - JsonNumber(s, "keyframes") - JsonNumber(s, "updates");
  EXPECT_NEAR(JsonNumber(s, "param_bits_per_frame"), JsonNumber(s, "param_bytes") * 8 / param_frames, 0.01);
  EXPECT_GT(JsonNumber(s, "knots"), 4);
  EXPECT_GT(JsonNumber(s, "fps"), 0);
  // Every record with a picture, and only those, says the scale it was coded at.
  size_t scales = 0;
  for (size_t at = s.find("\"picture_scale\""); at != std::string::npos; at = s.find("\"picture_scale\"", at + 1)) ++scales;
  EXPECT_EQ(double(scales), JsonNumber(s, "keyframes") + JsonNumber(s, "updates"));
  EXPECT_GE(JsonNumber(s, "picture_scale"), 1) << "frame 0's keyframe";
  const std::string d = ReadText(P("d.json"));
  EXPECT_EQ(JsonNumber(d, "frames"), 60) << d;
}

TEST_F(CliTest, OcclusionMakesNoKeyframeStormAndKeepsTheRate) {
  // Megamind.avi's right 360x264: a head rises into the picture from below
  // (frames 60-100) and the tracker loses half its knots twice within a
  // second. Keyframes for lost tracking come no sooner than the 2 seconds
  // of budget a keyframe takes after the one before (cuts alone may); in
  // between the view is kept, and the stream stays within 10 % of its rate.
  // (Before this rule: keyframes at frames 73 and 94, and 9.09 kbit/s.)
  const std::string data = "/usr/share/doc/opencv-doc/examples/data/Megamind.avi";
  ASSERT_EQ(std::system(("ffmpeg -nostdin -v error -y -i " + data + " -vf crop=360:264:300:0 -pix_fmt yuv420p " +
                         P("right.y4m").string())
                            .c_str()),
            0);
  const RunResult enc = Knotcast({"encode", "right.y4m", "-o", "r.kc", "--kbps", "8", "--stats", "r.json"}, 120);
  ASSERT_EQ(enc.code, 0) << Describe(enc);
  const std::string s = ReadText(P("r.json"));
  const double fps = JsonNumber(s, "fps_num") / JsonNumber(s, "fps_den");
  const int frames = static_cast<int>(JsonNumber(s, "frames"));
  ASSERT_GT(frames, 0) << s.substr(0, 400);
  int last_picture = -1, lost = 0;
  for (int frame = 0; frame < frames; ++frame) {
    const std::string reason = JsonText(FrameStats(s, frame), "keyframe");
    ASSERT_FALSE(reason.empty()) << "frame " << frame << " has no record";
    if (reason == "none") continue;
    if (reason == "tracking-lost") {
      ++lost;
      EXPECT_GE(frame - last_picture, 2.0 * fps) << "a keyframe for lost tracking at frame " << frame
                                                   << ", one at frame " << last_picture;
    }
    last_picture = frame;
  }
  EXPECT_GE(lost, 1) << "the head's entry should lose the tracking";
  EXPECT_NEAR(JsonNumber(s, "kbps") / 8, 1.0, 0.10) << s.substr(0, 400);
}

TEST_F(CliTest, AnUpdateNeverPredictsFromAViewItCannotDraw) {
  // FFmpeg's testsrc2 at 8 kbit/s: its moving boxes fold the stored views'
  // meshes, and one view update's second reference would have been a stored
  // view whose mesh, drawn at the knots shown, folds past the receiver's
  // drawing cap. The receiver refuses such an update, so the encoder stopped
  // ("cannot decode its own view update"); such views are no candidates now.
  ASSERT_TRUE(WriteTestsrc2("testsrc2.y4m", 10, ""));
  const RunResult enc = Knotcast({"encode", "testsrc2.y4m", "-o", "t.kc", "--kbps", "8", "--stats", "t.json"}, 120);
  ASSERT_EQ(enc.code, 0) << Describe(enc);
  EXPECT_GE(JsonNumber(ReadText(P("t.json")), "updates"), 1);
  const RunResult dec = Knotcast({"decode", "t.kc", "-o", "t.y4m"}, 60);
  ASSERT_EQ(dec.code, 0) << Describe(dec);
  EXPECT_EQ(ParseY4m(P("t.y4m")).frames, 300);
}

TEST_F(CliTest, CutsFasterThanTheBudgetRepaysDoNotRunAwayWithTheRate) {
  // FFmpeg's testsrc2 panned 12 pixels a frame: every frame is a cut. Each
  // made a keyframe (360 of them, 84.6 kbit/s at 8); once the budget is
  // deep in debt a new picture now waits a second or more after the last,
  // the picture holding meanwhile, and the debt stays bounded.
  ASSERT_TRUE(WriteTestsrc2("pan.y4m", 12, "-vf scroll=horizontal=0.05"));
  const RunResult enc = Knotcast({"encode", "pan.y4m", "-o", "p.kc", "--kbps", "8", "--stats", "p.json"}, 120);
  ASSERT_EQ(enc.code, 0) << Describe(enc);
  const std::string s = ReadText(P("p.json"));
  // Bounded by the debt at which pictures are held (2.5 s of budget) and
  // the keyframe that comes a second later: 9.8 kbit/s over 12 s.
  EXPECT_LT(JsonNumber(s, "kbps"), 8 * 1.3) << s.substr(0, 400);
  EXPECT_LE(JsonNumber(s, "keyframes"), 24) << s.substr(0, 400);
  int last_picture = -1, held = 0;
  for (int frame = 0; frame < 360; ++frame) {
    const std::string r = FrameStats(s, frame);
    ASSERT_FALSE(r.empty()) << "frame " << frame;
    if (JsonText(r, "keyframe") == "none") {
      held += JsonNumber(r, "bytes") <= 1;
      continue;
    }
    // (Held pictures repay the debt, so once it is under the threshold a cut
    // makes its picture at once again: 9-28 frames apart here.)
    if (last_picture >= 10) {
      EXPECT_GE(frame - last_picture, 5) << "keyframes at " << last_picture << " and " << frame;
    }
    last_picture = frame;
  }
  EXPECT_GT(held, 200);
  const RunResult dec = Knotcast({"decode", "p.kc", "-o", "p.y4m"}, 60);
  ASSERT_EQ(dec.code, 0) << Describe(dec);
  EXPECT_EQ(ParseY4m(P("p.y4m")).frames, 360);
}

TEST_F(CliTest, TheRateHoldsAtOneAndTwoKbps) {
  // Megamind.avi at 240x176: with 48 knots the knots alone cost about 1.5
  // kbit/s, and targets of 1 and 2 kbit/s came out at 1.99 and 2.26. The
  // default knot count falls with the rate (32 below 2.5, 16 below 1.5).
  ASSERT_TRUE(FfmpegClip("-i /usr/share/doc/opencv-doc/examples/data/Megamind.avi", "-vf scale=240:176:flags=area",
                         "m.y4m"));
  for (const char* kbps : {"1", "2"}) {
    SCOPED_TRACE(kbps);
    const RunResult enc = Knotcast({"encode", "m.y4m", "-o", "m.kc", "--kbps", kbps, "--stats", "m.json"}, 120);
    ASSERT_EQ(enc.code, 0) << Describe(enc);
    const std::string s = ReadText(P("m.json"));
    EXPECT_NEAR(JsonNumber(s, "kbps") / std::stod(kbps), 1.0, 0.15) << s.substr(0, 400);
  }
}

TEST_F(CliTest, KnotSearchDrawsAtLeastTheTrackersPictureWhereTheMeshFolds) {
  // Megamind.avi's left 360x264 made 30 fps: a head turns away and its
  // knots crowd until the mesh folds. The receiver draws the triangles
  // turned over under the rest; a knot search that weighs its bits at
  // almost nothing (lambda 1) must then draw a picture about as good as the
  // tracker's own knots (lambda 0) or better, at every knot packet. (When
  // it counted the hidden triangles' error it unfolded the mesh: 3.4 grey
  // levels worse at frame 33.)
  const std::string data = "/usr/share/doc/opencv-doc/examples/data/Megamind.avi";
  ASSERT_EQ(std::system(("ffmpeg -nostdin -v error -y -i " + data +
                         " -vf crop=360:264:0:0,fps=30 -frames:v 45 -pix_fmt yuv420p " + P("left.y4m").string())
                            .c_str()),
            0);
  std::string stats[2];
  for (int lambda : {0, 1}) {
    const std::string json = "l" + std::to_string(lambda) + ".json";
    const RunResult enc = Knotcast({"encode", "left.y4m", "-o", "l.kc", "--kbps", "6", "--step", "21", "--packet-rate",
                                    "5", "--knots", "64", "--rd-lambda", std::to_string(lambda), "--stats", json},
                                   120);
    ASSERT_EQ(enc.code, 0) << Describe(enc);
    stats[lambda] = ReadText(P(json));
  }
  const int frames = static_cast<int>(JsonNumber(stats[0], "frames"));
  ASSERT_EQ(frames, 45);
  int packets = 0;
  for (int frame = 0; frame < frames; ++frame) {
    const std::string tracker = FrameStats(stats[0], frame), searched = FrameStats(stats[1], frame);
    ASSERT_FALSE(tracker.empty() || searched.empty()) << "frame " << frame;
    if (JsonText(tracker, "keyframe") != "none" || JsonNumber(tracker, "bytes") <= 1) continue;
    ++packets;
    EXPECT_LE(JsonNumber(searched, "error"), JsonNumber(tracker, "error") + 1.5) << "frame " << frame;
  }
  EXPECT_GE(packets, 5);
}

TEST_F(CliTest, GlitchedFramesCostNoKeyframe) {
  // OpenCV's Megamind_bugy.avi: Megamind.avi with four single frames
  // glitched (a white box at frame 40, a black band at 75 and 95, a green
  // box at 100). With knots every few frames a cut frame's record waits a
  // frame: each glitch is seen to be unlike both neighbours, and the
  // receiver holds the picture through it. Knots every frame have no such
  // wait: each glitch is a cut and a keyframe, and the frame after it cuts
  // back to the scene before, shown again from memory with a knot refresh.
  // (Before both: keyframes at 40, 41, 75, 76, 95, 96 and 100, and 14.4
  // kbit/s at 8.)
  const std::string clip = "/usr/share/doc/opencv-doc/examples/data/Megamind_bugy.avi";
  const RunResult held = Knotcast({"encode", clip, "-o", "h.kc", "--stats", "h.json"}, 120);
  ASSERT_EQ(held.code, 0) << Describe(held);
  const std::string h = ReadText(P("h.json"));
  for (const int glitch : {40, 75, 95, 100}) {
    for (const int n : {glitch, glitch + 1}) {
      const std::string r = FrameStats(h, n);
      EXPECT_EQ(JsonText(r, "keyframe"), "none") << r;
      EXPECT_EQ(r.find("view_switch"), std::string::npos) << r;
    }
    EXPECT_LE(JsonNumber(FrameStats(h, glitch), "bytes"), 1) << "the glitch is held, not coded";
  }
  EXPECT_EQ(JsonNumber(h, "keyframes"), 5);  // the first two frames, 3 cuts
  EXPECT_NEAR(JsonNumber(h, "kbps") / 8, 1.0, 0.10);

  const RunResult every = Knotcast({"encode", clip, "-o", "e.kc", "--packet-interval", "1", "--stats", "e.json"}, 120);
  ASSERT_EQ(every.code, 0) << Describe(every);
  const std::string e = ReadText(P("e.json"));
  // By the third glitch the stream is over 2.5 s of budget in debt, and a
  // cut within a second of the last new picture holds the picture instead
  // (a cut storm would run away with the rate): the glitch at 95 is held,
  // and the frame after it still goes back to the view before. The real cut
  // at 98, three frames after, waits until a second after the keyframe at
  // 75 has passed, and the glitch at 100 is held within that wait.
  for (const int glitch : {40, 75, 95}) {
    if (glitch == 95) {
      EXPECT_EQ(JsonText(FrameStats(e, glitch), "keyframe"), "none") << FrameStats(e, glitch);
      EXPECT_LE(JsonNumber(FrameStats(e, glitch), "bytes"), 1) << FrameStats(e, glitch);
    } else {
      EXPECT_EQ(JsonText(FrameStats(e, glitch), "keyframe"), "scene-cut") << FrameStats(e, glitch);
    }
    const std::string back = FrameStats(e, glitch + 1);
    EXPECT_EQ(JsonText(back, "keyframe"), "none") << back;
    EXPECT_NE(back.find("\"view_switch\": 1"), std::string::npos) << back;
  }
  int cut_at = -1;
  for (int n = 98; n < 110 && cut_at < 0; ++n)
    if (JsonText(FrameStats(e, n), "keyframe") == "scene-cut") cut_at = n;
  EXPECT_GE(cut_at, 98);
  EXPECT_LE(cut_at, 75 + 31) << "a held cut comes a second after the last new picture";
  EXPECT_LE(JsonNumber(e, "keyframes"), 8);  // 12 before the glitches were told apart, 9 before cuts were held
  EXPECT_LT(JsonNumber(e, "kbps"), 12.5);  // 13.0 before cuts were held
  for (const char* kc : {"h.kc", "e.kc"}) {
    ASSERT_EQ(Knotcast({"decode", kc, "-o", "d.y4m"}).code, 0) << kc;
    EXPECT_EQ(ParseY4m(P("d.y4m")).frames, 270) << kc;
  }
}

TEST_F(CliTest, ThinPlateSplineWarpIsRecordedAndDecoded) {
  WriteClip("clip.y4m", 30);
  const RunResult enc = Knotcast({"encode", "clip.y4m", "-o", "tps.kc", "--warp", "tps"});
  ASSERT_EQ(enc.code, 0) << Describe(enc);
  auto reader = ContainerReader::Open(P("tps.kc").string());
  ASSERT_TRUE(reader.ok()) << reader.status().message();
  EXPECT_EQ(reader.value()->stream().warp, WarpKind::kThinPlateSpline);
  const RunResult dec = Knotcast({"decode", "tps.kc", "-o", "out.y4m"});
  ASSERT_EQ(dec.code, 0) << Describe(dec);
  EXPECT_EQ(ParseY4m(P("out.y4m")).frames, 30);
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "bad.kc", "--warp", "spline"}), P("bad.kc"), "bad warp");
}

TEST_F(CliTest, InbetweeningFollowsThePacketIntervalUnlessGiven) {
  WriteClip("clip.y4m", 20);  // 30 fps: knots every 4th frame at 8 kbit/s
  auto inbetween_of = [&](const std::vector<std::string>& extra) {
    std::vector<std::string> args = {"encode", "clip.y4m", "-o", "i.kc"};
    args.insert(args.end(), extra.begin(), extra.end());
    const RunResult r = Knotcast(args);
    EXPECT_EQ(r.code, 0) << Describe(r);
    auto reader = ContainerReader::Open(P("i.kc").string());
    EXPECT_TRUE(reader.ok());
    return reader.ok() ? reader.value()->stream().inbetween : InbetweenKind::kLinear;
  };
  EXPECT_EQ(inbetween_of({}), InbetweenKind::kRbfTime);
  EXPECT_EQ(inbetween_of({"--packet-interval", "2"}), InbetweenKind::kLinear);
  EXPECT_EQ(inbetween_of({"--packet-rate", "5"}), InbetweenKind::kRbfTime);
  EXPECT_EQ(inbetween_of({"--inbetween", "linear"}), InbetweenKind::kLinear);
  EXPECT_EQ(inbetween_of({"--packet-interval", "2", "--inbetween", "rbf"}), InbetweenKind::kRbfTime);
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "bad.kc", "--inbetween", "cubic"}), P("bad.kc"), "bad kind");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "bad.kc", "--packet-rate", "5", "--packet-interval", "2"}),
                     P("bad.kc"), "both");
}

// The SSIM FFmpeg's filter gives DISTORTED against REFERENCE ("All").
double PlainFfmpegSsim(const fs::path& distorted, const fs::path& reference) {
  const std::string cmd = "ffmpeg -nostdin -hide_banner -i '" + distorted.string() + "' -i '" + reference.string() +
                          "' -lavfi '[0:v][1:v]ssim' -f null - 2>&1";
  std::FILE* f = popen(cmd.c_str(), "r");
  if (!f) return std::nan("");
  std::string out;
  char line[512];
  while (std::fgets(line, sizeof line, f)) out += line;
  pclose(f);
  std::smatch m;
  return std::regex_search(out, m, std::regex("All:([0-9.]+)")) ? std::stod(m[1]) : std::nan("");
}

TEST_F(CliTest, BenchParamsReportsWhatTheKnotsCost) {
  WriteClip("clip.y4m", 45);
  const RunResult r = Knotcast({"bench", "--suite", "params", "clip.y4m", "--knots", "40", "--json"}, 300);
  ASSERT_EQ(r.code, 0) << Describe(r);
  for (const char* key : {"frames", "fps", "knots", "param_bits_per_frame", "param_bits_per_packet", "packets_per_second",
                          "param_kbps", "kbps", "keyframes", "ssim"})
    EXPECT_FALSE(std::isnan(JsonNumber(r.out, key))) << key << " missing: " << r.out.substr(0, 300);
  EXPECT_EQ(JsonNumber(r.out, "frames"), 45);
  EXPECT_GT(JsonNumber(r.out, "param_bits_per_frame"), 0);
  // The same encode through `encode --stats` gives the same figure, and its
  // decoded frames the same SSIM by plain FFmpeg.
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--knots", "40", "--stats", "s.json"}).code, 0);
  EXPECT_NEAR(JsonNumber(r.out, "param_bits_per_frame"), JsonNumber(ReadText(P("s.json")), "param_bits_per_frame"), 1e-3);
  ASSERT_EQ(Knotcast({"decode", "a.kc", "-o", "a.y4m"}).code, 0);
  EXPECT_NEAR(JsonNumber(r.out, "ssim"), PlainFfmpegSsim(P("a.y4m"), P("clip.y4m")), 1e-4);
  // Two precisions without --step: the default step (6 at 240x176) and the
  // compact point (14, lambda 300, a ceiling of 46 knot bits a frame, 5
  // packets a second, the face's knots' error counted twice), each with the
  // simple coder at that step.
  const size_t at = r.out.find("\"precisions\"");
  ASSERT_NE(at, std::string::npos) << r.out.substr(0, 400);
  const std::string precisions = r.out.substr(at);
  const size_t compact_at = precisions.find("\"step\": 14");
  ASSERT_NE(compact_at, std::string::npos) << precisions;
  EXPECT_EQ(JsonNumber(precisions, "step"), 6);
  const std::string compact = precisions.substr(compact_at);
  EXPECT_EQ(JsonNumber(compact, "rd_lambda"), 300);
  EXPECT_EQ(JsonNumber(compact, "knot_bits"), 46);
  EXPECT_EQ(JsonNumber(compact, "packet_rate"), 5);
  EXPECT_EQ(JsonNumber(compact, "face_weight"), 2);
  EXPECT_EQ(JsonNumber(precisions, "face_weight"), 1);  // the default step's: the options'
  const size_t simple_at = compact.find("\"simple\"");
  ASSERT_NE(simple_at, std::string::npos) << compact;
  const std::string simple = compact.substr(simple_at);
  EXPECT_EQ(JsonNumber(simple, "rd_lambda"), 0);
  EXPECT_EQ(JsonNumber(simple, "history"), 0);
  EXPECT_EQ(JsonNumber(simple, "knot_bits"), 0);
  const double verdict = JsonNumber(compact, "no_ssim_loss");
  EXPECT_TRUE(verdict == 0 || verdict == 1) << compact;
  // The compact rows are those encodes as the encoder makes them by hand.
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "c.kc", "--knots", "40", "--step", "14", "--rd-lambda", "300",
                      "--knot-bits", "46", "--packet-rate", "5", "--face-weight", "2", "--stats", "c.json"})
                .code,
            0);
  const size_t knotcast_at = compact.find("\"knotcast\"");
  ASSERT_NE(knotcast_at, std::string::npos);
  EXPECT_NEAR(JsonNumber(compact.substr(knotcast_at), "param_bits_per_frame"),
              JsonNumber(ReadText(P("c.json")), "param_bits_per_frame"), 1e-3);
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "s.kc", "--knots", "40", "--step", "14", "--rd-lambda", "0",
                      "--no-history", "--packet-rate", "5", "--stats", "ss.json"})
                .code,
            0);
  EXPECT_NEAR(JsonNumber(simple, "param_bits_per_frame"), JsonNumber(ReadText(P("ss.json")), "param_bits_per_frame"), 1e-3);
  ASSERT_EQ(Knotcast({"decode", "s.kc", "-o", "s.y4m"}).code, 0);
  EXPECT_NEAR(JsonNumber(simple, "ssim"), PlainFfmpegSsim(P("s.y4m"), P("clip.y4m")), 1e-4);
  // With a step given, one precision: that step.
  const RunResult one = Knotcast({"bench", "--suite", "params", "clip.y4m", "--knots", "40", "--step", "9", "--roi",
                                  "40,40,96,80", "--json"},
                                 300);
  ASSERT_EQ(one.code, 0) << Describe(one);
  EXPECT_EQ(JsonNumber(one.out, "step"), 9);
  EXPECT_EQ(one.out.find("\"step\": 14"), std::string::npos);
  EXPECT_EQ(JsonNumber(one.out, "width"), 240);
  const size_t roi_at = one.out.find("\"roi\"");
  ASSERT_NE(roi_at, std::string::npos) << one.out.substr(0, 400);
  EXPECT_EQ(JsonNumber(one.out.substr(roi_at), "width"), 96);
  EXPECT_FALSE(std::isnan(JsonNumber(one.out, "face_ssim")));
  const RunResult bad = Knotcast({"bench", "--suite", "nonsense", "clip.y4m"});
  EXPECT_NE(bad.code, 0);
  EXPECT_EQ(std::count(bad.err.begin(), bad.err.end(), '\n'), 1) << bad.err;
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "bad.kc", "--knot-bits", "-1"}), P("bad.kc"), "knot-bits");
  const RunResult bad_roi = Knotcast({"bench", "--suite", "params", "clip.y4m", "--roi", "1,2,3"});
  EXPECT_NE(bad_roi.code, 0);
  EXPECT_EQ(std::count(bad_roi.err.begin(), bad_roi.err.end(), '\n'), 1) << bad_roi.err;
}

// The rate-quality suite on a short clip: its reports exist and agree with
// what plain ffmpeg says of the same streams.
TEST_F(CliTest, BenchRateQualityReportsAgreeWithPlainFfmpeg) {
  WriteClip("clip.y4m", 40);
  const RunResult r = Knotcast({"bench", "clip.y4m", "--out", P("rq").string(), "--kbps", "6,12", "--codecs", "x264",
                                "--max-points", "3", "--roi", "40,40,96,80", "--keep"},
                               300);
  ASSERT_EQ(r.code, 0) << Describe(r);
  const std::string json = ReadText(P("rq/report.json")), md = ReadText(P("rq/report.md"));
  ASSERT_FALSE(json.empty());
  EXPECT_NE(md.find("BD-rate"), std::string::npos);
  const cv::Mat plot = cv::imread(P("rq/rd.png").string());
  ASSERT_FALSE(plot.empty());
  EXPECT_EQ(plot.cols, 1440);  // SSIM and PSNR panels
  EXPECT_FALSE(std::isnan(JsonNumber(json, "face_ssim")));
  // x264's first point (crf 51) again, by hand: its bitrate and SSIM.
  const size_t at = json.find("\"setting\": \"crf 51\"");
  ASSERT_NE(at, std::string::npos) << json.substr(0, 400);
  const std::string point = json.substr(at, 300);
  const fs::path stream = P("mine.264");
  ASSERT_EQ(std::system(("ffmpeg -nostdin -v error -y -i '" + P("rq/scratch/source0.y4m").string() +
                         "' -c:v libx264 -preset veryslow -tune ssim -crf 51 -g 100000 -keyint_min 100000 "
                         "-sc_threshold 0 -threads 1 -f h264 '" + stream.string() + "'")
                            .c_str()),
            0);
  const double kbps = fs::file_size(stream) * 8.0 / (40 / 30.0) / 1000.0;
  EXPECT_NEAR(JsonNumber(point, "kbps"), kbps, 0.01 * kbps);
  const std::string ssim_cmd = "ffmpeg -nostdin -hide_banner -i '" + stream.string() + "' -i '" +
                               P("clip.y4m").string() + "' -lavfi '[0:v][1:v]ssim' -f null - 2>&1";
  std::FILE* f = popen(ssim_cmd.c_str(), "r");
  ASSERT_NE(f, nullptr);
  std::string out;
  char line[512];
  while (std::fgets(line, sizeof line, f)) out += line;
  pclose(f);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(out, m, std::regex("All:([0-9.]+)"))) << out;
  EXPECT_NEAR(JsonNumber(point, "ssim"), std::stod(m[1]), 0.002);
  std::printf("x264 crf 51: report %.3f kbit/s SSIM %.4f; by hand %.3f kbit/s SSIM %.4f\n", JsonNumber(point, "kbps"),
              JsonNumber(point, "ssim"), kbps, std::stod(m[1]));
  // Bad settings: one line, non-zero, no report.
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"bench", "clip.y4m", "--out", "bad", "--codecs", "x265"},
        {"bench", "clip.y4m", "--out", "bad", "--kbps", "6,,8"},
        {"bench", "clip.y4m", "--out", "bad", "--max-points", "1"},
        {"bench", "--suite", "params", "clip.y4m", "--codecs", "x264"}})
    ExpectCleanFailure(Knotcast(args), P("bad"), args[4] + " " + args[5]);
}

TEST_F(CliTest, BenchScalingAndSpeedSuitesReport) {
  WriteClip("clip.y4m", 30);
  const RunResult sc = Knotcast({"bench", "--suite", "scaling", "clip.y4m", "--out", P("sc").string(), "--sizes",
                                 "128x72,256x144", "--kbps", "6"},
                                300);
  ASSERT_EQ(sc.code, 0) << Describe(sc);
  const std::string json = ReadText(P("sc/scaling.json"));
  EXPECT_NE(json.find("\"width\": 128"), std::string::npos) << json;
  EXPECT_NE(json.find("\"width\": 256"), std::string::npos) << json;
  EXPECT_GT(JsonNumber(json, "knotcast_kbps"), 0);
  EXPECT_FALSE(cv::imread(P("sc/scaling.png").string()).empty());
  EXPECT_FALSE(fs::exists(P("sc/scratch"))) << "the scaled clips are removed";

  const RunResult sp = Knotcast({"bench", "--suite", "speed", "clip.y4m", "--repeats", "1", "--json"}, 300);
  ASSERT_EQ(sp.code, 0) << Describe(sp);
  for (const char* key : {"knotcast_encode_fps", "knotcast_decode_fps", "x264_ultrafast_encode_fps", "h264_decode_fps",
                          "encode_ratio_vs_x264_ultrafast", "decode_ratio_vs_h264"})
    EXPECT_GT(JsonNumber(sp.out, key), 0) << key << ": " << sp.out.substr(0, 400);
  EXPECT_NEAR(JsonNumber(sp.out, "encode_ratio_vs_x264_ultrafast"),
              JsonNumber(sp.out, "knotcast_encode_fps") / JsonNumber(sp.out, "x264_ultrafast_encode_fps"), 1e-3);
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"bench", "--suite", "scaling", "clip.y4m", "--sizes", "10x10", "--out", "bad"},
        {"bench", "--suite", "scaling", "clip.y4m", "--sizes", "+320x180", "--out", "bad"},
        {"bench", "--suite", "scaling", "clip.y4m", "--sizes", "320x 180", "--out", "bad"},
        {"bench", "--suite", "speed", "clip.y4m", "--repeats", "0"},
        {"bench", "--suite", "speed", "clip.y4m", "--codecs", "x264"}})
    ExpectCleanFailure(Knotcast(args), P("bad"), args[4]);
}

TEST_F(CliTest, DecodeToAviKeepsFrameCountAndSize) {
  WriteClip("clip.y4m", 30);
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face"}).code, 0);
  const RunResult dec = Knotcast({"decode", "a.kc", "-o", "out.avi"});
  ASSERT_EQ(dec.code, 0) << Describe(dec);
  cv::VideoCapture cap(P("out.avi").string(), cv::CAP_FFMPEG);
  ASSERT_TRUE(cap.isOpened());
  cv::Mat f;
  int n = 0;
  while (cap.read(f)) {
    EXPECT_EQ(f.cols, 240);
    EXPECT_EQ(f.rows, 176);
    ++n;
  }
  EXPECT_EQ(n, 30);
  EXPECT_NEAR(cap.get(cv::CAP_PROP_FPS), 30.0, 1e-3);
}

TEST_F(CliTest, DecodePastAFileSizeLimitFailsCleanly) {
  // A write past RLIMIT_FSIZE fails as one past a full disk does. OpenCV's
  // writer does not report it: a truncated avi or mp4 was kept, exit 0.
  const fs::path kc = EncodedClip(30);
  auto limited = [&](int kib, const std::string& out) {
    const auto t0 = Clock::now();
    return Wait(Start("/bin/bash", {"-c", "ulimit -f " + std::to_string(kib) + "; exec \"$0\" \"$@\"", KNOTCAST_BIN,
                                    "decode", kc.string(), "-o", out}),
                t0);
  };
  for (const std::string out : {"out.avi", "out.mp4", "out.y4m"}) {
    const RunResult whole = limited(100000, out);
    ASSERT_EQ(whole.code, 0) << out << ": " << Describe(whole);
    const uintmax_t size = fs::file_size(P(out));
    fs::remove(P(out));
    ASSERT_GT(size, 4096u) << out;
    ExpectCleanFailure(limited(int(size / 1024 / 2), out), P(out), out + " past half its size");
  }
}

TEST_F(CliTest, OddSizeRoundTrip) {
  // An odd-sized input (a webcam crop) encodes. Its decode to y4m keeps the
  // size; avi and mp4 (whose writers need even sizes) must either keep it
  // too or refuse cleanly, never write a cropped picture.
  const fs::path src = WriteClip("odd.y4m", 12, 30, 1, 241, 177);
  const Probe in = FfProbe(src);
  ASSERT_EQ(in.width, 241) << "the test's own input";
  ASSERT_EQ(in.height, 177);
  ASSERT_EQ(in.frames, 12);
  const RunResult enc = Knotcast({"encode", "odd.y4m", "-o", "odd.kc", "--no-face"});
  ASSERT_EQ(enc.code, 0) << Describe(enc);
  for (const char* name : {"out.y4m", "out.avi", "out.mp4"}) {
    const RunResult dec = Knotcast({"decode", "odd.kc", "-o", name});
    if (std::string(name) != "out.y4m" && dec.code != 0) {
      ExpectCleanFailure(dec, P(name), name);
      continue;
    }
    ASSERT_EQ(dec.code, 0) << name << ": " << Describe(dec);
    const Probe out = FfProbe(P(name));
    EXPECT_EQ(out.width, 241) << name;
    EXPECT_EQ(out.height, 177) << name;
    EXPECT_EQ(out.frames, 12) << name;
  }
}

TEST_F(CliTest, FrameRatesAndLengthsArePreserved) {
  // Common and unusual rates, and clips of one and two frames.
  struct Clip {
    uint32_t num, den;
    int frames;
  };
  for (const Clip& c : {Clip{25, 1, 6}, Clip{24000, 1001, 5}, Clip{15, 2, 4}, Clip{1, 1, 3}, Clip{120, 1, 5},
                        Clip{30, 1, 1}, Clip{30, 1, 2}}) {
    const std::string rate = std::to_string(c.num) + ":" + std::to_string(c.den);
    SCOPED_TRACE(rate + ", " + std::to_string(c.frames) + " frames");
    WriteClip("r.y4m", c.frames, c.num, c.den);
    const RunResult enc = Knotcast({"encode", "r.y4m", "-o", "r.kc", "--no-face"});
    ASSERT_EQ(enc.code, 0) << Describe(enc);
    const RunResult dec = Knotcast({"decode", "r.kc", "-o", "r_out.y4m"});
    ASSERT_EQ(dec.code, 0) << Describe(dec);
    const Y4m out = ParseY4m(P("r_out.y4m"));
    EXPECT_TRUE(out.well_formed);
    EXPECT_EQ(out.rate, rate);
    EXPECT_EQ(out.frames, c.frames);
    fs::remove(P("r_out.y4m"));
  }
}

TEST_F(CliTest, TooSmallInputIsRefused) {
  WriteClip("tiny.y4m", 3, 30, 1, 8, 8);
  ExpectCleanFailure(Knotcast({"encode", "tiny.y4m", "-o", "tiny.kc"}), P("tiny.kc"), "8x8 input");
}

TEST_F(CliTest, FailureLeavesExistingOutputAlone) {
  // A failed run neither deletes nor overwrites a file already at the output path.
  const fs::path kc = EncodedClip(6);
  std::vector<uint8_t> cut = ReadBytes(kc);
  cut.resize(cut.size() - 3);
  WriteBytes(P("cut.kc"), cut);
  std::ofstream(P("out.y4m")) << "precious";
  std::ofstream(P("a.kc")) << "precious";
  const RunResult dec = Knotcast({"decode", "cut.kc", "-o", "out.y4m"});
  EXPECT_NE(dec.code, 0) << Describe(dec);
  EXPECT_EQ(ReadText(P("out.y4m")), "precious");
  std::ofstream(P("notes.y4m")) << "not a video\n";
  const RunResult enc = Knotcast({"encode", "notes.y4m", "-o", "a.kc"});
  EXPECT_NE(enc.code, 0) << Describe(enc);
  EXPECT_EQ(ReadText(P("a.kc")), "precious");
  for (const auto& e : fs::directory_iterator(dir_))
    EXPECT_EQ(e.path().filename().string().find(".part"), std::string::npos) << e.path();
}

TEST_F(CliTest, HelpExitsZero) {
  for (const char* cmd : {"encode", "decode", "demo", "send", "recv"}) {
    const RunResult r = Knotcast({cmd, "--help"});
    EXPECT_EQ(r.code, 0) << cmd << ": " << Describe(r);
    EXPECT_EQ(r.out.rfind("usage: knotcast", 0), 0u) << cmd << ": " << r.out;
    EXPECT_TRUE(r.err.empty()) << cmd << ": " << r.err;
  }
  const RunResult top = Knotcast({"--help"});
  EXPECT_EQ(top.code, 0);
  EXPECT_NE(top.out.find("encode"), std::string::npos);
}

TEST_F(CliTest, MissingInputFile) {
  ExpectCleanFailure(Knotcast({"encode", "missing.y4m", "-o", "a.kc"}), P("a.kc"), "encode missing");
  ExpectCleanFailure(Knotcast({"decode", "missing.kc", "-o", "out.y4m"}), P("out.y4m"), "decode missing");
}

TEST_F(CliTest, EmptyFile) {
  WriteBytes(P("empty.y4m"), {});
  WriteBytes(P("empty.kc"), {});
  ExpectCleanFailure(Knotcast({"encode", "empty.y4m", "-o", "a.kc"}), P("a.kc"), "encode empty");
  ExpectCleanFailure(Knotcast({"decode", "empty.kc", "-o", "out.y4m"}), P("out.y4m"), "decode empty");
}

TEST_F(CliTest, TextFileNamedAvi) {
  std::ofstream(P("notes.avi")) << "these are not the frames you are looking for\n";
  ExpectCleanFailure(Knotcast({"encode", "notes.avi", "-o", "a.kc"}), P("a.kc"), "encode text .avi");
  // And a text file given to decode, and a knotcast file given to encode.
  ExpectCleanFailure(Knotcast({"decode", "notes.avi", "-o", "out.y4m"}), P("out.y4m"), "decode text");
  WriteBytes(P("stream.kc"), {'K', 'N', 'C', 'T', 0});
  ExpectCleanFailure(Knotcast({"encode", "stream.kc", "-o", "b.kc"}), P("b.kc"), "encode a .kc");
}

TEST_F(CliTest, DirectoryAsInput) {
  fs::create_directory(P("dir.y4m"));
  fs::create_directory(P("dir.kc"));
  ExpectCleanFailure(Knotcast({"encode", "dir.y4m", "-o", "a.kc"}), P("a.kc"), "encode directory");
  ExpectCleanFailure(Knotcast({"decode", "dir.kc", "-o", "out.y4m"}), P("out.y4m"), "decode directory");
}

// Offsets of each record's payload in a (version 3 on) .kc file: [begin,
// end); an empty record of a run, or from version 6 one a knot record stands
// for, is an empty span where that record ends.
std::vector<std::pair<size_t, size_t>> PacketSpans(const std::vector<uint8_t>& d, size_t* header_end) {
  auto varint = [&](size_t* pos) {
    uint64_t v = 0;
    for (int s = 0; *pos < d.size(); s += 7) {
      const uint8_t b = d[(*pos)++];
      v |= uint64_t(b & 0x7F) << s;
      if (!(b & 0x80)) break;
    }
    return v;
  };
  size_t pos = 4;
  const size_t header_len = varint(&pos);
  auto info = DecodeStreamHeader(d.data() + pos, header_len);
  EXPECT_TRUE(info.ok());
  pos += header_len;
  *header_end = pos;
  std::vector<std::pair<size_t, size_t>> spans;
  while (pos < d.size()) {
    const uint64_t head = varint(&pos), kind = head & 3, len = head >> 2;
    if (kind == 3) {
      spans.insert(spans.end(), len, {pos, pos});
      continue;
    }
    spans.push_back({pos, pos + len});
    pos += len;
    if ((kind == 1 || kind == 2) && info.ok() && info->version >= 6) {
      auto span = PeekMotionSpan(d.data() + pos - len, len, info->version, info->packet_interval);
      EXPECT_TRUE(span.ok());
      if (span.ok()) spans.insert(spans.end(), span.value() - 1, {pos, pos});
    }
  }
  return spans;
}

// A .kc file's bytes and where its records are.
struct EncodedFile {
  std::vector<uint8_t> bytes;
  size_t header_end = 0;
  std::vector<std::pair<size_t, size_t>> spans;
};

EncodedFile ReadEncoded(const fs::path& kc) {
  EncodedFile f;
  f.bytes = ReadBytes(kc);
  f.spans = PacketSpans(f.bytes, &f.header_end);
  return f;
}

TEST_F(CliTest, TruncatedKc) {
  const auto [full, header_end, spans] = ReadEncoded(EncodedClip());
  ASSERT_EQ(spans.size(), 20u);
  const std::vector<size_t> cuts = {1, 3, 4, 5, header_end - 1, header_end, header_end + 1,
                                    (spans[0].first + spans[0].second) / 2, spans[0].second, spans[1].second,
                                    (spans[10].first + spans[10].second) / 2, spans[10].first, full.size() - 1};
  for (size_t cut : cuts) {
    WriteBytes(P("cut.kc"), std::vector<uint8_t>(full.begin(), full.begin() + cut));
    ExpectCleanFailure(Knotcast({"decode", "cut.kc", "-o", "out.y4m"}), P("out.y4m"),
                       "truncated at " + std::to_string(cut) + " of " + std::to_string(full.size()));
  }
}

TEST_F(CliTest, CorruptedKc) {
  // Flipped bytes in the keyframe (its picture and its knots) and in
  // parameter packets. A corruption may decode to another valid picture;
  // what matters is no crash, no hang, and on error no output.
  const auto [full, header_end, spans] = ReadEncoded(EncodedClip());
  ASSERT_EQ(spans.size(), 20u);
  wire::Packet first;
  ASSERT_TRUE(first.ParseFromArray(full.data() + spans[0].first, int(spans[0].second - spans[0].first)));
  ASSERT_TRUE(first.has_keyframe());
  std::vector<std::vector<size_t>> flips;  // each: positions to flip together
  const size_t k0 = spans[0].first, k1 = spans[0].second;
  for (int i = 1; i < 8; ++i) flips.push_back({k0 + (k1 - k0) * i / 8});
  flips.push_back({k0, k0 + 1, k0 + 2, k0 + 3});  // the keyframe's field tags
  for (size_t p = 1; p < spans.size(); p += 3) {
    const size_t b = spans[p].first, e = spans[p].second;
    if (b >= e) continue;  // an empty record has no byte to flip
    flips.push_back({b});
    if (e > b + 2) flips.push_back({b + 2, e - 1});
  }
  std::mt19937 rng(3);
  for (int i = 0; i < 6; ++i) {
    std::vector<size_t> many;
    for (int j = 0; j < 30; ++j) many.push_back(header_end + rng() % (full.size() - header_end));
    flips.push_back(many);
  }
  int refused = 0, decoded = 0;
  for (const auto& f : flips) {
    std::vector<uint8_t> bad = full;
    for (size_t pos : f) bad[pos] ^= 0xFF;
    WriteBytes(P("bad.kc"), bad);
    const RunResult r = Knotcast({"decode", "bad.kc", "-o", "out.y4m"}, 60);
    const std::string what = "flip at " + std::to_string(f[0]);
    ASSERT_FALSE(r.timed_out) << what;
    ASSERT_FALSE(r.signaled) << what << ": " << Describe(r);
    if (r.code != 0) {
      ExpectCleanFailure(r, P("out.y4m"), what);
      ++refused;
    } else {
      const Y4m out = ParseY4m(P("out.y4m"));
      EXPECT_EQ(out.frames, 20) << what;
      fs::remove(P("out.y4m"));
      ++decoded;
    }
  }
  std::printf("corruptions: %d refused, %d decoded to some picture\n", refused, decoded);
  EXPECT_GT(refused, 0);
}

TEST_F(CliTest, NewerVersionRefused) {
  const fs::path kc = EncodedClip(5);
  const std::vector<uint8_t> full = ReadBytes(kc);
  size_t header_end = 0;
  PacketSpans(full, &header_end);
  wire::StreamHeader h;
  size_t pos = 4, len = 0;
  for (int s = 0;; s += 7) {
    const uint8_t b = full[pos++];
    len |= size_t(b & 0x7F) << s;
    if (!(b & 0x80)) break;
  }
  ASSERT_TRUE(h.ParseFromArray(full.data() + pos, int(len)));
  EXPECT_EQ(h.version(), kBitstreamVersion);
  auto with_header = [&](const wire::StreamHeader& hd) {
    std::vector<uint8_t> out = {'K', 'N', 'C', 'T'};
    const std::string b = hd.SerializeAsString();
    out.push_back(static_cast<uint8_t>(b.size()));  // headers are short: one-byte varint
    out.insert(out.end(), b.begin(), b.end());
    out.insert(out.end(), full.begin() + header_end, full.end());
    return out;
  };
  // The rewriting itself is faithful: the same header decodes.
  WriteBytes(P("same.kc"), with_header(h));
  EXPECT_EQ(Knotcast({"decode", "same.kc", "-o", "same.y4m"}).code, 0);
  h.set_version(kBitstreamVersion + 1);
  WriteBytes(P("new.kc"), with_header(h));
  const RunResult r = Knotcast({"decode", "new.kc", "-o", "out.y4m"});
  ExpectCleanFailure(r, P("out.y4m"), "newer version");
  EXPECT_NE(r.err.find("version"), std::string::npos) << r.err;

  wire::StreamHeader big = h;
  big.set_version(kBitstreamVersion);
  big.set_width(100000);
  big.set_height(100000);
  WriteBytes(P("big.kc"), with_header(big));
  ExpectCleanFailure(Knotcast({"decode", "big.kc", "-o", "out.y4m"}), P("out.y4m"), "100000x100000");
  big.set_width(0);
  big.set_height(0);
  WriteBytes(P("zero.kc"), with_header(big));
  ExpectCleanFailure(Knotcast({"decode", "zero.kc", "-o", "out.y4m"}), P("out.y4m"), "0x0");
  // A size within limits but not the keyframe's: the picture is refused.
  big.set_width(480);
  big.set_height(352);
  WriteBytes(P("other.kc"), with_header(big));
  ExpectCleanFailure(Knotcast({"decode", "other.kc", "-o", "out.y4m"}), P("out.y4m"), "wrong size");
}

TEST_F(CliTest, UnknownOptionsAndMissingArguments) {
  WriteClip("clip.y4m", 5);
  const fs::path a = P("a.kc");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--frobnicate"}), a, "unknown option");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m"}), a, "missing -o");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o"}), a, "-o without value");
  ExpectCleanFailure(Knotcast({"encode", "-o", "a.kc"}), a, "missing input");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--kbps", "lots"}), a, "bad --kbps");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--knots", "2"}), a, "bad --knots");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--knot-search", "9"}), a, "bad --knot-search");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--step", "0"}), a, "bad --step");
  ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "x.y4m", "-o", "a.kc"}), a, "two inputs");
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face"}).code, 0);
  const fs::path out = P("out.y4m");
  ExpectCleanFailure(Knotcast({"decode", "a.kc", "-o", "out.y4m", "--bogus"}), out, "decode unknown option");
  ExpectCleanFailure(Knotcast({"decode", "a.kc"}), out, "decode missing -o");
  ExpectCleanFailure(Knotcast({"decode", "a.kc", "-o", "out.txt"}), P("out.txt"), "unknown output format");
  ExpectCleanFailure(Knotcast({"decode", "a.kc", "-o", "no/such/dir/out.y4m"}), P("no/such/dir/out.y4m"),
                     "unwritable output");
  ExpectCleanFailure(Knotcast({"demo", "--bogus"}), P("knotcast-demo"), "demo unknown option");
}

// A UDP port of 127.0.0.1 that was free a moment ago.
int FreeUdpPort() {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof a;
  int port = 0;
  if (fd >= 0 && bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
      getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0)
    port = ntohs(a.sin_port);
  if (fd >= 0) close(fd);
  return port;
}

TEST_F(CliTest, SendAndRecvOverLoopbackAndFromStdin) {
  // knotcast recv in one process, knotcast send in another, real UDP on
  // 127.0.0.1: every frame arrives, equal to decoding the same clip's .kc
  // through recv --stdin.
  WriteClip("clip.y4m", 45);
  const int port = FreeUdpPort();
  ASSERT_GT(port, 0);
  RunResult received;
  std::thread recv([&] {
    received = Knotcast({"recv", "--listen", std::to_string(port), "-o", "got.y4m", "--json", "recv.json"}, 60, "recv");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the receiver listens
  const RunResult sent = Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:" + std::to_string(port), "--no-face"}, 60,
                                  "send");
  recv.join();
  ASSERT_EQ(sent.code, 0) << Describe(sent);
  ASSERT_EQ(received.code, 0) << Describe(received);
  EXPECT_NE(sent.out.find("sent 45 frames"), std::string::npos) << sent.out;
  EXPECT_EQ(ParseY4m(P("got.y4m")).frames, 45);
  EXPECT_EQ(JsonNumber(ReadText(P("recv.json")), "concealed"), 0);
  // The stdin path: a .kc file's packets through the receiver's command.
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face"}).code, 0);
  const RunResult piped = Knotcast({"recv", "--stdin", "-o", "piped.y4m"}, 60, "", P("a.kc"));
  ASSERT_EQ(piped.code, 0) << Describe(piped);
  EXPECT_EQ(ParseY4m(P("piped.y4m")).frames, 45);
  ExpectCleanFailure(Knotcast({"recv", "--stdin", "-o", "bad.y4m"}, 60, "", P("clip.y4m")), P("bad.y4m"),
                     "recv --stdin of something that is not a .kc file");
}

TEST_F(CliTest, RecvAvatarShowsAnotherFaceMovedByTheStream) {
  // The man's stream drives the woman's picture: over loopback and from a
  // .kc file alike, every frame is the avatar's size, and it moves.
  WriteFaces(P("woman.png"), P("man.y4m"));
  ASSERT_EQ(Knotcast({"encode", "man.y4m", "-o", "man.kc"}).code, 0);
  const RunResult piped = Knotcast({"recv", "--stdin", "-o", "piped.y4m", "--avatar", "woman.png"}, 60, "", P("man.kc"));
  ASSERT_EQ(piped.code, 0) << Describe(piped);
  EXPECT_NE(piped.out.find("40 frames driven by the stream's knots, 0 shown still, 1 correspondences"),
            std::string::npos) << piped.out;
  cv::VideoCapture got(P("piped.y4m").string());
  cv::Mat first, f, woman = cv::imread(P("woman.png").string());
  ASSERT_TRUE(got.read(first));
  EXPECT_EQ(first.size(), woman.size());
  double most = 0;
  while (got.read(f)) most = std::max(most, cv::norm(f, first, cv::NORM_L1) / double(f.total()));
  EXPECT_GT(most, 1.0);  // mean absolute change per pixel, summed over channels

  const int port = FreeUdpPort();
  ASSERT_GT(port, 0);
  RunResult received;
  std::thread recv([&] {
    received = Knotcast({"recv", "--listen", std::to_string(port), "-o", "net.y4m", "--avatar", "woman.png"}, 60, "recv");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const RunResult sent = Knotcast({"send", "man.y4m", "--to", "127.0.0.1:" + std::to_string(port)}, 60, "send");
  recv.join();
  ASSERT_EQ(sent.code, 0) << Describe(sent);
  ASSERT_EQ(received.code, 0) << Describe(received);
  EXPECT_NE(received.out.find("avatar: 40 frames driven"), std::string::npos) << received.out;
  EXPECT_EQ(ParseY4m(P("net.y4m")).frames, 40);
  ExpectCleanFailure(Knotcast({"recv", "--stdin", "-o", "bad.y4m", "--avatar", "missing.png"}, 60, "", P("man.kc")),
                     P("bad.y4m"), "missing avatar");
}

TEST_F(CliTest, SealedSendAndRecvNeedTheSameKey) {
  WriteClip("clip.y4m", 30);
  const RunResult k = Knotcast({"keygen", "-o", "a.key"});
  ASSERT_EQ(k.code, 0) << Describe(k);
  struct stat st;
  ASSERT_EQ(stat(P("a.key").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  EXPECT_EQ(st.st_size, 32);
  ASSERT_EQ(Knotcast({"keygen", "-o", "b.key"}).code, 0);
  ExpectCleanFailure(Knotcast({"keygen", "-o", "a.key"}), P("never"), "keygen over an existing key");
  EXPECT_EQ(ReadBytes(P("a.key")).size(), 32u) << "the existing key is untouched";
  for (const std::string& recv_key : {std::string("a.key"), std::string("b.key")}) {
    const int port = FreeUdpPort();
    ASSERT_GT(port, 0);
    RunResult received;
    std::thread recv([&] {
      received = Knotcast({"recv", "--listen", std::to_string(port), "-o", "got.y4m", "--key", recv_key}, 60, "recv");
    });
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    const RunResult sent = Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:" + std::to_string(port), "--no-face",
                                     "--key", "a.key"},
                                    60, "send");
    recv.join();
    ASSERT_EQ(sent.code, 0) << Describe(sent);
    if (recv_key == "a.key") {
      ASSERT_EQ(received.code, 0) << Describe(received);
      EXPECT_EQ(ParseY4m(P("got.y4m")).frames, 30);
      EXPECT_NE(received.out.find("sealed: 0 datagrams rejected"), std::string::npos) << received.out;
      fs::remove(P("got.y4m"));
    } else {
      ExpectCleanFailure(received, P("got.y4m"), "the wrong key: nothing shown");
    }
  }
  WriteBytes(P("short.key"), {1, 2, 3});
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:9", "--key", "short.key"}), P("never"),
                     "a key file of 3 bytes");
  ExpectCleanFailure(Knotcast({"recv", "--listen", "9", "-o", "x.y4m", "--key", "missing.key"}), P("x.y4m"),
                     "a missing key file");
}

TEST_F(CliTest, SendAndRecvRefuseBadArguments) {
  WriteClip("clip.y4m", 5);
  const fs::path none = P("never");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m"}), none, "send without --to");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1"}), none, "no port");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:0"}), none, "port 0");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:70000"}), none, "port too large");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "somewhere:5000"}), none, "not an address");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:5000", "--impair", "loss=2"}), none, "bad impairment");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:5000", "--bundle", "0"}), none, "bad bundle");
  ExpectCleanFailure(Knotcast({"send", "missing.y4m", "--to", "127.0.0.1:5000"}), none, "missing input");
  ExpectCleanFailure(Knotcast({"recv", "-o", "r.y4m"}), P("r.y4m"), "recv without --listen");
  ExpectCleanFailure(Knotcast({"recv", "--listen", "70000", "-o", "r.y4m"}), P("r.y4m"), "recv bad port");
  ExpectCleanFailure(Knotcast({"recv", "--listen", "5000"}), P("r.y4m"), "recv without -o");
  ExpectCleanFailure(Knotcast({"demo", "clip.y4m", "--impair", "colour=3"}), P("knotcast-demo"), "demo bad impairment");
  ExpectCleanFailure(Knotcast({"demo", "clip.y4m", "--no-net", "--impair", "loss=0.1"}), P("knotcast-demo"),
                     "impairment without the network");
}

TEST_F(CliTest, DemoReportsBetterThanFrozen) {
  WriteClip("clip.y4m", 30);
  const RunResult r = Knotcast({"demo", "clip.y4m", "--out", "d", "--json", "r.json", "--no-face"}, 120);
  ASSERT_EQ(r.code, 0) << Describe(r);
  const std::string j = ReadText(P("r.json"));
  const double ssim = JsonNumber(j, "ssim"), frozen = JsonNumber(j, "frozen_ssim");
  EXPECT_GT(ssim, frozen + 0.1) << j.substr(0, 300);
  EXPECT_EQ(JsonNumber(j, "frames"), 30);
  EXPECT_TRUE(fs::exists(P("d/side_by_side.mp4")));
  EXPECT_EQ(ParseY4m(P("d/decoded.y4m")).frames, 30);
}

TEST_F(CliTest, AnimateKeysThenInbetween) {
  WriteClip("clip.y4m", 25);
  const RunResult k = Knotcast({"animate", "keys", "clip.y4m", "-o", "keys.json", "--every", "4"});
  ASSERT_EQ(k.code, 0) << Describe(k);
  const std::string keys = ReadText(P("keys.json"));
  EXPECT_NE(keys.find("\"knots\""), std::string::npos);
  EXPECT_TRUE(fs::exists(P("keys-0000.png")) && fs::exists(P("keys-0024.png")));
  // Keys at frames 0, 4, ..., 24 at 30 fps: 25 frames back at 30 fps.
  const RunResult in = Knotcast({"animate", "inbetween", "--keys", "keys.json", "-o", "out.y4m"});
  ASSERT_EQ(in.code, 0) << Describe(in);
  EXPECT_NE(in.out.find("25 frames from 7 keys"), std::string::npos) << in.out;
  const RunResult half = Knotcast({"animate", "inbetween", "--keys", "keys.json", "-o", "half.y4m", "--fps", "15",
                                   "--kernel", "gaussian", "--warp", "tps"});
  ASSERT_EQ(half.code, 0) << Describe(half);
  EXPECT_NE(half.out.find("13 frames"), std::string::npos) << half.out;

  // Bad keys files: one line, nothing written.
  auto bad = [&](const std::string& text, const std::string& what) {
    WriteBytes(P("bad.json"), std::vector<uint8_t>(text.begin(), text.end()));
    ExpectCleanFailure(Knotcast({"animate", "inbetween", "--keys", "bad.json", "-o", "bad.y4m"}), P("bad.y4m"), what);
  };
  bad("{\"keys\": [", "truncated JSON");
  bad("[1, 2]", "not an object");
  bad("{\"keys\": [{\"time\": 0, \"image\": \"keys-0000.png\", \"knots\": [[1, 2]]}]}", "one key");
  bad("{\"keys\": [{\"time\": 0, \"image\": \"keys-0000.png\", \"knots\": [[1, 2]]},"
      " {\"time\": 1, \"image\": \"missing.png\", \"knots\": [[1, 2]]}]}", "missing image");
  bad("{\"keys\": [{\"time\": 0, \"image\": \"keys-0000.png\", \"knots\": [[1, 2]]},"
      " {\"time\": 1, \"image\": \"keys-0004.png\", \"knots\": [[1, 2], [3, 4]]}]}", "knot counts differ");
  bad("{\"keys\": [{\"time\": 0, \"image\": \"keys-0000.png\", \"knots\": [[1, \"x\"]]},"
      " {\"time\": 1, \"image\": \"keys-0004.png\", \"knots\": [[1, 2]]}]}", "a knot is not a number");
  bad("{\"keys\": [{\"time\": 0, \"image\": \"keys-0000.png\", \"knots\": [[1, 2]]},"
      " {\"time\": 0, \"image\": \"keys-0004.png\", \"knots\": [[1, 2]]}]}", "same time");
  bad("{\"fps\": -3, \"keys\": []}", "bad fps");
  ExpectCleanFailure(Knotcast({"animate", "inbetween", "--keys", "keys.json", "-o", "bad.y4m", "--kernel", "spline"}),
                     P("bad.y4m"), "bad kernel");
  ExpectCleanFailure(Knotcast({"animate", "inbetween", "--keys", "nothere.json", "-o", "bad.y4m"}), P("bad.y4m"),
                     "missing keys file");
  ExpectCleanFailure(Knotcast({"animate", "frobnicate"}), P("bad.y4m"), "unknown animate command");
}

TEST_F(CliTest, AnimateLearnWritesAContactSheet) {
  ASSERT_EQ(Knotcast({"animate", "head-examples", "-o", "ex.json"}).code, 0);
  const RunResult r = Knotcast({"animate", "learn", "--examples", "ex.json", "-o", "sheet.png", "--grid", "5",
                                "--video", "path.y4m", "--path-frames", "10", "--network", "hyperbf",
                                "--kernel", "multiquadric"});
  ASSERT_EQ(r.code, 0) << Describe(r);
  EXPECT_NE(r.out.find("5 examples framed"), std::string::npos) << r.out;
  const cv::Mat sheet = cv::imread(P("sheet.png").string());
  EXPECT_EQ(sheet.cols, 5 * (320 + 6) + 6);
  EXPECT_EQ(sheet.rows, 5 * (320 + 6) + 6);
  EXPECT_TRUE(fs::exists(P("path.y4m")));
  auto bad = [&](const std::string& text, const std::string& what) {
    WriteBytes(P("bad.json"), std::vector<uint8_t>(text.begin(), text.end()));
    ExpectCleanFailure(Knotcast({"animate", "learn", "--examples", "bad.json", "-o", "bad.png"}), P("bad.png"), what);
  };
  bad("{\"examples\": [{\"params\": [0], \"knots\": [[1, 2]]}, {\"params\": [1], \"knots\": [[1, 3]]}]}",
      "no size or edges");
  bad("{\"width\": 64, \"height\": 64, \"edges\": [[0, 5]], \"examples\": [{\"params\": [0], \"knots\": [[1, 2]]},"
      " {\"params\": [1], \"knots\": [[1, 3]]}]}", "edge out of range");
  bad("{\"width\": 64, \"height\": 64, \"edges\": [[0, 0]], \"examples\": [{\"params\": [0], \"knots\": [[1, 2]]},"
      " {\"params\": [1, 2], \"knots\": [[1, 3]]}]}", "param counts differ");
  bad("{\"width\": 64, \"height\": 64, \"edges\": [[0, 0]], \"examples\": [{\"params\": [0], \"knots\": [[1, 2]]},"
      " {\"params\": [0], \"knots\": [[1, 3]]}]}", "two examples at one point");
}

TEST_F(CliTest, AnimateRetargetDrivesAnotherFace) {
  WriteFaces(P("woman.png"), P("man.y4m"));
  const RunResult r = Knotcast({"animate", "retarget", "--prototype", "man.y4m", "--target", "woman.png", "-o",
                                "out.y4m", "--mode", "scaled", "--side-by-side"},
                               120);
  ASSERT_EQ(r.code, 0) << Describe(r);
  EXPECT_NE(r.out.find("40 frames"), std::string::npos) << r.out;
  EXPECT_TRUE(fs::exists(P("out.y4m")));
  // No face in the target: a clean refusal that says what to give instead.
  cv::Mat flat(200, 200, CV_8UC3, cv::Scalar(90, 120, 150));
  ASSERT_TRUE(cv::imwrite(P("flat.png").string(), flat));
  const RunResult nf = Knotcast({"animate", "retarget", "--prototype", "man.y4m", "--target", "flat.png", "-o", "bad.y4m"});
  ExpectCleanFailure(nf, P("bad.y4m"), "no face");
  EXPECT_NE(nf.err.find("--target-knots"), std::string::npos) << nf.err;
  // Knots given by hand on both (as for a cartoon, where no face is found):
  // nine points on the man's face, the same on the target at half the size.
  std::string proto = "{\"knots\": [", target = "{\"knots\": [";
  for (int j = 0; j < 3; ++j)
    for (int i = 0; i < 3; ++i) {
      const int x = 280 + 60 * i, y = 150 + 80 * j;
      proto += (i || j ? ", [" : "[") + std::to_string(x) + ", " + std::to_string(y) + "]";
      target += (i || j ? ", [" : "[") + std::to_string(200 + x / 2) + ", " + std::to_string(60 + y / 2) + "]";
    }
  proto += "]}";
  WriteBytes(P("proto.json"), std::vector<uint8_t>(proto.begin(), proto.end()));
  const std::string target_end = target + "]}";
  WriteBytes(P("target.json"), std::vector<uint8_t>(target_end.begin(), target_end.end()));
  const RunResult byhand = Knotcast({"animate", "retarget", "--prototype", "man.y4m", "--target", "woman.png", "-o",
                                     "byhand.y4m", "--prototype-knots", "proto.json", "--target-knots", "target.json"},
                                    120);
  ASSERT_EQ(byhand.code, 0) << Describe(byhand);
  EXPECT_NE(byhand.out.find("40 frames, 9 knots driving the target (size ratio 0.50)"), std::string::npos) << byhand.out;
  WriteBytes(P("few.json"), {'{', '"', 'k', 'n', 'o', 't', 's', '"', ':', '[', '[', '1', ',', '2', ']', ']', '}'});
  ExpectCleanFailure(Knotcast({"animate", "retarget", "--prototype", "man.y4m", "--target", "woman.png", "-o",
                               "bad.y4m", "--target-knots", "few.json"}),
                     P("bad.y4m"), "knot count differs");
}

TEST_F(CliTest, AnUnwritableFiguresPathFailsBeforeTheWork) {
  // --stats and --json files are written after the work; a path that cannot
  // be written was found only then, and the run's main output stayed behind.
  WriteClip("clip.y4m", 10);
  fs::create_directory(P("dir.json"));
  for (const std::string bad : {"no/such/dir/f.json", "dir.json"}) {
    ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face", "--stats", bad}), P("a.kc"),
                       "encode --stats " + bad);
    ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face"}).code, 0);
    ExpectCleanFailure(Knotcast({"decode", "a.kc", "-o", "out.y4m", "--stats", bad}), P("out.y4m"),
                       "decode --stats " + bad);
    ExpectCleanFailure(Knotcast({"recv", "--stdin", "-o", "r.y4m", "--json", bad}, 60, "", P("a.kc")), P("r.y4m"),
                       "recv --stdin --json " + bad);
    ExpectCleanFailure(Knotcast({"demo", "clip.y4m", "--no-net", "--no-face", "--out", "d", "--json", bad}), P("d"),
                       "demo --json " + bad);
    fs::remove(P("a.kc"));
    // recv --listen refuses at once instead of after its wait for a sender.
    const RunResult listen = Knotcast({"recv", "--listen", std::to_string(FreeUdpPort()), "-o", "r.y4m", "--json", bad});
    ExpectCleanFailure(listen, P("r.y4m"), "recv --listen --json " + bad);
    EXPECT_LT(listen.seconds, 1.0) << "recv --listen --json " << bad;
    // send refuses before it sends anything.
    const int sock = socket(AF_INET, SOCK_DGRAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof addr;
    ASSERT_EQ(bind(sock, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
    ASSERT_EQ(getsockname(sock, reinterpret_cast<sockaddr*>(&addr), &len), 0);
    const RunResult sent = Knotcast({"send", "clip.y4m", "--no-face", "--to",
                                     "127.0.0.1:" + std::to_string(ntohs(addr.sin_port)), "--json", bad});
    ExpectCleanFailure(sent, P("never"), "send --json " + bad);
    char byte;
    EXPECT_LT(recv(sock, &byte, 1, MSG_DONTWAIT), 0) << "send --json " << bad << " sent a datagram";
    close(sock);
  }
}

TEST_F(CliTest, RecvFromStdinWritesItsJson) {
  // recv --stdin took --json and wrote nothing.
  const fs::path kc = EncodedClip(20);
  const RunResult r = Knotcast({"recv", "--stdin", "-o", "r.y4m", "--json", "r.json"}, 60, "", kc);
  ASSERT_EQ(r.code, 0) << Describe(r);
  const std::string j = ReadText(P("r.json"));
  EXPECT_EQ(JsonNumber(j, "frames"), 20) << j;
  EXPECT_EQ(JsonNumber(j, "bytes"), double(fs::file_size(kc))) << j;
  EXPECT_EQ(ParseY4m(P("r.y4m")).frames, 20);
}

// The copy of its standard input that process `pid` (recv --stdin) has open; empty when none.
std::string OpenStdinCopy(pid_t pid) {
  std::error_code ec;
  for (fs::directory_iterator e("/proc/" + std::to_string(pid) + "/fd", ec), end; !ec && e != end; e.increment(ec)) {
    const std::string target = fs::read_symlink(e->path(), ec).string();
    if (target.rfind("/tmp/knotcast_stdin_", 0) == 0) return target;
  }
  return "";
}

// Whether process `pid` has a handler for `sig` (its SigCgt in /proc).
bool Catches(pid_t pid, int sig) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("SigCgt:", 0) == 0) return (std::stoull(line.substr(7), nullptr, 16) >> (sig - 1)) & 1;
  return false;
}

TEST_F(CliTest, AnInterruptLeavesNoTemporaries) {
  // SIGINT or SIGTERM in the middle of a run: a non-zero exit with one line,
  // and no temporary left (the signal's default action left them all).
  WriteClip("clip.y4m", 300);
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face"}).code, 0);
  // When `ready` (waited for at most 20 s), `sig`.
  auto signal_when = [&](pid_t pid, const std::function<bool()>& ready, int sig) {
    const auto t0 = Clock::now();
    while (!ready() && Clock::now() - t0 < std::chrono::seconds(20))
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    EXPECT_TRUE(ready()) << "the run never got ready";
    kill(pid, sig);
  };
  {
    const auto t0 = Clock::now();
    const pid_t pid = Start(KNOTCAST_BIN, {"encode", "clip.y4m", "-o", "b.kc", "--no-face"});
    // Once the program runs (it encodes for seconds then).
    signal_when(pid, [&] { return Catches(pid, SIGINT); }, SIGINT);
    ExpectCleanFailure(Wait(pid, t0), P("b.kc"), "encode, SIGINT");
  }
  for (const int sig : {SIGINT, SIGTERM}) {
    const auto t0 = Clock::now();
    const pid_t pid = Start(KNOTCAST_BIN, {"decode", "a.kc", "-o", "out.avi"});
    signal_when(pid, [&] { return fs::exists(P(".part-out.avi")); }, sig);
    ExpectCleanFailure(Wait(pid, t0), P("out.avi"), "decode, signal " + std::to_string(sig));
  }
  // recv --stdin, its standard input held open: its copy of it is removed.
  ASSERT_EQ(mkfifo(P("fifo").c_str(), 0600), 0);
  const auto t0 = Clock::now();
  const pid_t pid = Start(KNOTCAST_BIN, {"recv", "--stdin", "-o", "r.y4m"}, "", P("fifo"));
  const int fifo = open(P("fifo").c_str(), O_WRONLY);
  ASSERT_GE(fifo, 0);
  const std::vector<uint8_t> kc = ReadBytes(P("a.kc"));
  ASSERT_EQ(write(fifo, kc.data(), kc.size() / 2), ssize_t(kc.size() / 2));
  std::string copy;
  signal_when(pid, [&] { return !(copy = OpenStdinCopy(pid)).empty(); }, SIGTERM);
  const RunResult r = Wait(pid, t0);
  close(fifo);
  ExpectCleanFailure(r, P("r.y4m"), "recv --stdin, SIGTERM");
  EXPECT_FALSE(copy.empty() || fs::exists(copy)) << copy << " was left behind";
}

TEST_F(CliTest, NumbersArePlainDecimalsAndCountsWhole) {
  // strtod took hexadecimal, inf and exponents, and a count was cut to an integer.
  WriteClip("clip.y4m", 5);
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"--kbps", "0x10"}, {"--kbps", "inf"},  {"--kbps", "nan"},         {"--kbps", "1e1"},
      {"--kbps", " 8"},   {"--kbps", "8 "},   {"--knots", "4.5"},        {"--knots", "0x20"},
      {"--step", "2.5"},  {"--quality", "."}, {"--packet-interval", "+2"}, {"--face-weight", "-"}};
  for (const auto& [option, value] : bad)
    ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face", option, value}), P("a.kc"),
                       option + " " + value);
  ExpectCleanFailure(Knotcast({"recv", "--listen", "0x1000", "-o", "r.y4m"}), P("r.y4m"), "--listen 0x1000");
  ExpectCleanFailure(Knotcast({"send", "clip.y4m", "--to", "127.0.0.1:0x1000"}), P("never"), "--to port 0x1000");
  ExpectCleanFailure(Knotcast({"bench", "clip.y4m", "--kbps", "4,0x8", "--out", "b"}), P("b"), "--kbps 4,0x8");
  // Plain decimals still go, a whole count with a point too.
  const RunResult ok =
      Knotcast({"encode", "clip.y4m", "-o", "a.kc", "--no-face", "--kbps", "8.5", "--knots", "40.0", "--step", "06"});
  EXPECT_EQ(ok.code, 0) << Describe(ok);
}

TEST_F(CliTest, EncodeOutputRoiAndBenchInputsAreChecked) {
  WriteClip("clip.y4m", 10);
  // encode -o takes only a .kc name (decode tells formats by the extension).
  for (const std::string out : {"a.y4m", "a", "a.kc.txt"})
    ExpectCleanFailure(Knotcast({"encode", "clip.y4m", "-o", out, "--no-face"}), P(out), "encode -o " + out);
  ASSERT_EQ(Knotcast({"encode", "clip.y4m", "-o", "b.KC", "--no-face"}).code, 0);
  // --roi inside the 240x176 picture.
  // (And digits only: sscanf took a sign, blanks and numbers past int.)
  for (const std::string roi : {"200,0,64,64", "0,150,64,64", "0,0,256,64", "+0,0,64,64", "0, 0,64,64",
                                "0,0,64,4294967360"}) {
    ExpectCleanFailure(Knotcast({"demo", "clip.y4m", "--no-net", "--no-face", "--out", "d", "--roi", roi}), P("d"),
                       "demo --roi " + roi);
    ExpectCleanFailure(Knotcast({"bench", "clip.y4m", "--out", "b", "--codecs", "x264", "--kbps", "8", "--frames", "2",
                                 "--max-points", "2", "--roi", roi}), P("b"),
                       "bench --roi " + roi);
    ExpectCleanFailure(Knotcast({"bench", "--suite", "params", "clip.y4m", "--roi", roi}), P("never"),
                       "bench --suite params --roi " + roi);
  }
  // bench on a clip it cannot read: one line, before anything is made.
  std::ofstream(P("notes.avi")) << "not a video\n";
  for (const std::string clip : {"missing.y4m", "notes.avi"}) {
    ExpectCleanFailure(Knotcast({"bench", clip, "--out", "b", "--codecs", "x264"}), P("b"), "bench " + clip);
    ExpectCleanFailure(Knotcast({"bench", "--suite", "params", clip}), P("never"), "bench --suite params " + clip);
  }
}

TEST_F(CliTest, AY4mCutShortGetsANote) {
  // A .y4m whose last frame is cut short: its whole frames are encoded, and
  // stderr says what was left out (the reader dropped it silently).
  const fs::path src = WriteClip("clip.y4m", 10);
  std::vector<uint8_t> d = ReadBytes(src);
  d.resize(d.size() - 1000);
  WriteBytes(P("cut.y4m"), d);
  const RunResult r = Knotcast({"encode", "cut.y4m", "-o", "a.kc", "--no-face", "--stats", "s.json"});
  ASSERT_EQ(r.code, 0) << Describe(r);
  EXPECT_EQ(JsonNumber(ReadText(P("s.json")), "frames"), 9);
  EXPECT_EQ(r.err.rfind("knotcast: note: ", 0), 0u) << r.err;
  EXPECT_NE(r.err.find("cut short"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  // A whole one gets none.
  const RunResult whole = Knotcast({"encode", "clip.y4m", "-o", "b.kc", "--no-face"});
  ASSERT_EQ(whole.code, 0) << Describe(whole);
  EXPECT_EQ(whole.err, "");
}

TEST_F(CliTest, UnknownCommandFails) {
  const RunResult r = Knotcast({"frobnicate"});
  EXPECT_FALSE(r.signaled);
  EXPECT_NE(r.code, 0);
  EXPECT_EQ(r.err.rfind("knotcast: unknown command frobnicate", 0), 0u) << r.err;
  const RunResult none = Knotcast({});
  EXPECT_NE(none.code, 0);
}

}  // namespace
}  // namespace knotcast
