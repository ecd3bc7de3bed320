// knotcast: the command-line program. See ../shared/DESIGN.md for the contract
// and `knotcast COMMAND --help` for each command.
#include <malloc.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <csignal>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <initializer_list>
#include <set>
#include <string>
#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

#include <opencv2/core/utils/logger.hpp>
#include <opencv2/imgproc.hpp>

#include "animate_command.h"
#include "animation_suite.h"
#include "command_line.h"
#include "params_suite.h"
#include "pipeline.h"
#include "quality.h"
#include "rate_quality.h"
#include "speed_suite.h"
#include "streaming.h"
#include "video_io.h"

namespace kd = knotcast::demo;
using kd::Args;
using kd::ChoiceOption;
using kd::Fail;
using kd::NumberOption;
using kd::Parse;
using kd::SameFile;
using kd::ToNumber;

namespace {

constexpr const char* kDefaultClip = "/usr/share/doc/opencv-doc/examples/data/Megamind.avi";
constexpr const char* kSecondClip = "/usr/share/doc/opencv-doc/examples/data/vtest.avi";

const char* kUsage =
    "usage: knotcast COMMAND [ARGS]\n"
    "  encode INPUT -o OUT.kc [--kbps N] [--knots N] [--quality Q] [--step S] [--packet-interval N]\n"
    "         [--packet-rate R] [--inbetween linear|rbf] [--warp mesh|tps] [--no-face] [--rd-lambda L]\n"
    "         [--knot-bits B] [--face-weight W] [--knot-search N] [--no-history] [--stats FILE.json]\n"
    "  decode IN.kc -o OUT.y4m|OUT.avi|OUT.mp4 [--stats FILE.json]\n"
    "  send INPUT --to HOST:PORT [encode's options] [--impair SPEC] [--json FILE] [--key FILE]\n"
    "  recv --listen PORT -o OUT.y4m [--show] [--json FILE] [--avatar IMAGE] [--key FILE]\n"
    "       or   recv --stdin -o OUT.y4m [--json FILE] < IN.kc\n"
    "  keygen -o FILE     a new 32-byte key for send/recv --key (mode 0600)\n"
    "  demo [INPUT] [encode's options] [--impair SPEC] [--no-net] [--out DIR] [--roi x,y,w,h] [--json FILE]\n"
    "  bench [INPUT...] --out DIR [--codecs LIST] [--kbps LIST] [--roi x,y,w,h]   rate-quality against\n"
    "         x264/VP9/AV1; bench --suite scaling|speed|params|animation|naive-pixels ...\n"
    "  animate keys|inbetween|learn|head-examples|retarget ...   animation from examples\n"
    "Run `knotcast COMMAND --help` for details.\n";

const char* kSendHelp =
    "usage: knotcast send INPUT --to HOST:PORT [options]\n"
    "Encodes INPUT at its frame rate (a live source) and streams it over UDP to a knotcast recv, in\n"
    "datagrams of at most 1200 bytes; serves the receiver's keyframe and refresh requests and NACKs.\n"
    "  --to HOST:PORT    the receiver (an IP address; use 127.0.0.1 for this machine)\n"
    "  --impair SPEC     impair what is sent, e.g. loss=0.1,burst=3,reorder=0.05,dup=0.02,tamper=0.01,delay=40ms,\n"
    "                    jitter=20ms,rate=64kbit,seed=1 (every key optional)\n"
    "  --bundle N        up to N knot packets share a datagram, 1..16 (default 1): fewer headers on the\n"
    "                    wire for up to N-1 packet intervals more latency\n"
    "  --json FILE       write the figures as JSON\n"
    "  --key FILE        seal every datagram both ways (ChaCha20-Poly1305) under the 32-byte key in FILE\n"
    "                    (knotcast keygen); the receiver needs the same key\n"
    "  --fixed-rate      keep --kbps whatever the link does; by default the rate falls (to an eighth\n"
    "                    at the most) while the receiver says it is more than a second behind, and\n"
    "                    comes back once it has caught up\n"
    "  and encode's options (see encode --help)\n";

const char* kRecvHelp =
    "usage: knotcast recv --listen PORT -o OUT.y4m [--show] [--json FILE] [--avatar IMAGE]\n"
    "       knotcast recv --stdin -o OUT.y4m [--json FILE] < IN.kc\n"
    "Receives one stream from knotcast send and writes every frame it rebuilds (lost records are\n"
    "concealed: the output never stops); ends when the sender says so or after 3 s of silence.\n"
    "  --listen PORT     UDP port to listen on, 1..65535\n"
    "  -o OUT            y4m, avi or mp4, written whole or not at all\n"
    "  --show            also show the frames in a window, when a display exists\n"
    "  --stdin           read a .kc file's packets from standard input instead of the network\n"
    "  --json FILE       write the figures as JSON (with --stdin decode's: frames, duration_s, bytes,\n"
    "                    kbps, fps)\n"
    "  --key FILE        take only datagrams sealed under the key in FILE (send --key); the rest are\n"
    "                    rejected and counted\n"
    "  --avatar IMAGE    show the face in IMAGE moved by the stream's knots instead of the stream's\n"
    "                    pictures (parallel deformation, modulated by size; the face found again at each\n"
    "                    keyframe); OUT then has IMAGE's size\n";

const char* kBenchHelp =
    "usage: knotcast bench [INPUT...] --out DIR [options]              rate-quality (the default suite)\n"
    "       knotcast bench --suite scaling [INPUT] --out DIR [--sizes WxH,...] [--kbps N] [--frames N]\n"
    "       knotcast bench --suite speed [INPUT] [--kbps N] [--repeats N] [--frames N] [--json]\n"
    "       knotcast bench --suite params [INPUT...] [options]\n"
    "       knotcast bench --suite animation [INPUT...] [--every N] [--frames N] [--json]\n"
    "       knotcast bench --suite naive-pixels [--out DIR] [--examples N] [--json]\n"
    "Rate-quality: knotcast at a ladder of --kbps and each classical codec through ffmpeg at\n"
    "constant-quality ladders that bracket knotcast's range (one keyframe, one thread, raw streams),\n"
    "measured with FFmpeg's ssim and psnr filters, full frame and face. Writes DIR/report.json,\n"
    "DIR/report.md and DIR/rd.png, with BD-rates and the saving at equal SSIM. Inputs default to\n"
    "OpenCV's Megamind.avi and vtest.avi (opencv-doc) and 'synthetic', a 320x240 textured scene\n"
    "moving by a known smooth deformation, made on the spot. Where a codec's ladder cannot come down\n"
    "to knotcast's rates it also runs at 1/2 and 1/4 size and frame rate (\"any size/rate\").\n"
    "  --out DIR         where the report goes (default knotcast-bench)\n"
    "  --codecs LIST     of x264 (veryslow, tune ssim), x264rt (veryfast, zerolatency), vp9 (libvpx-vp9\n"
    "                    good), av1 (libaom-av1) (default: all four)\n"
    "  --kbps LIST       knotcast's rates, kbit/s (default 4,6,8,12,16)\n"
    "  --roi x,y,w,h     the face region to judge (default: the face the tracker finds)\n"
    "  --frames N        only the first N frames of each input\n"
    "  --max-points N    classical points per codec and clip, 2..30 (default 10)\n"
    "  --keep            keep DIR/scratch (the streams, the decoded videos and ffmpeg's log)\n"
    "  --knots N, ... as for encode\n"
    "Scaling: INPUT (default Megamind.avi) scaled and centre-cropped to each size (default 320x180,\n"
    "640x360, 1280x720, 1920x1080), knotcast at --kbps (default 8) and the rate x264 veryslow needs for\n"
    "the same SSIM, at that size and at any smaller size/rate: DIR/scaling.json, .md and .png.\n"
    "Speed: whole-process encode and decode of INPUT (default Megamind.avi) by knotcast, x264\n"
    "ultrafast/zerolatency and FFmpeg's H.264 decoder, one thread each, the median of --repeats runs\n"
    "(default 3), as ratios; with knotcast_bench beside the program, its Google Benchmark figures too.\n"
    "Params: what the knots cost: encodes each INPUT (default: OpenCV's Megamind.avi) and reports the\n"
    "parameter bits per frame (knot packets' bytes x 8 / frames that are not keyframes), knots, packets\n"
    "a second, the bitrate and SSIM (frame and face). Then, at fixed knot steps, knotcast's coder\n"
    "against the simple one at the same step (--rd-lambda 0 --no-history): bits and SSIM of both, and\n"
    "whether knotcast loses any SSIM. The steps: --step with --rd-lambda when given, else the default\n"
    "step (6 at 240x176) and the compact point (7/3 of it, lambda 300, --knot-bits 46, 5 knot packets a\n"
    "second, --face-weight 2). Only temporary files are written.\n"
    "  --knots N         tracked knots (default 64)\n"
    "  --step S          knot step in 1/8 pixel, 1..64 (default: rate control from the frame size)\n"
    "  --roi x,y,w,h     the face region to judge (default: the face the tracker finds)\n"
    "  --kbps N          target bitrate (default 8)\n"
    "  --packet-rate R   knot packets a second (default: automatic)\n"
    "  --quality Q, --inbetween linear|rbf, --warp mesh|tps, --no-face, --rd-lambda L, --knot-bits B,\n"
    "  --face-weight W, --knot-search N,\n"
    "  --no-history, --keyframe-codec av1|webp, --no-view-updates, --no-tone as for encode\n"
    "  --json            print JSON instead of a table\n"
    "Animation: multi-D in-betweening of the synthetic wire-frame head from 5 examples (knot error at\n"
    "unseen parameters, per kernel, RBF and HyperBF), 1-D in-betweening of each INPUT (default\n"
    "Megamind.avi and vtest.avi) with every --every-th (default 4) tracked frame a key (knot error\n"
    "against the tracker, SSIM against the source), and retargeting on synthetic truth made from the\n"
    "first INPUT's first face.\n"
    "Naive-pixels: the paper's Appendix 2: a wire-frame cube's pictures learned directly from the view\n"
    "direction (--examples directions, default 40) against its corners learned and drawn; writes\n"
    "DIR/naive_pixels.png (default DIR knotcast-bench) and prints the errors.\n";

const char* kEncodeHelp =
    "usage: knotcast encode INPUT -o OUT.kc [options]\n"
    "Encodes any video OpenCV reads (y4m, avi, mp4, ...) into a knotcast stream.\n"
    "  -o OUT.kc         output file, named .kc (written whole or not at all)\n"
    "  --kbps N          target bitrate of the whole stream, keyframes included (default 8); 0: fixed quality\n"
    "  --quality Q       keyframe picture quality 1..100 when --kbps 0 (default 50)\n"
    "  --keyframe-codec av1|webp  how keyframe pictures are coded (default av1: 20-50 % fewer bytes\n"
    "                    than WebP at equal SSIM, slower to encode)\n"
    "  --knots N         tracked knots, 4..1024 (default 96; 48 below 8 kbit/s,\n"
    "                    32 below 2.5, 16 below 1.5); fixed border knots are added\n"
    "  --step S          knot quantiser step in 1/8 pixel, 1..64 (default: from the frame size)\n"
    "  --packet-interval N  send knots every N frames, 1..16, in-betweened by the decoder (adds N-1\n"
    "                    frames of latency; default: about 5 per second below 6 kbit/s, 8 below 24 kbit/s, else 1)\n"
    "  --packet-rate R   send knots about R times a second (0.5..1000): --packet-interval fps/R\n"
    "  --inbetween linear|rbf  how the decoder moves the knots between packets: on straight lines or\n"
    "                    along an RBF in time through the last packets (default: rbf when packets are 4 or\n"
    "                    more frames apart, else linear); recorded in the stream\n"
    "  --warp mesh|tps   how the decoder warps a view: triangle mesh (default) or thin-plate spline,\n"
    "                    smooth across the mesh's seams; recorded in the stream\n"
    "  --no-face         do not look for a face; spread the knots over the frame\n"
    "  --rd-lambda L     weight of a knot's bits against its triangles' error when its step is chosen\n"
    "                    (default 100; 0: the tracker's knots as they are)\n"
    "  --knot-bits B     a ceiling on the knots' mean bits a frame (knot records over the frames that\n"
    "                    are not keyframes or view updates): the weight above rises, up to 16 times\n"
    "                    --rd-lambda, while the stream is over it (default 0: none)\n"
    "  --face-weight W   the error of knots seeded on the face counts W times in that choice, 1..16\n"
    "                    (default 1: every knot alike)\n"
    "  --knot-search N   passes of that choice over all the knots, 1..8 (default 4): after the first, a\n"
    "                    knot whose triangles changed tries a step further or back on each axis\n"
    "  --no-history      knot packets do not predict from earlier motion (a loss then costs one frame's\n"
    "                    motion until the next keyframe instead of putting the knots off until a refresh)\n"
    "  --no-view-updates a refresh within a shot is a keyframe, not an AV1 inter picture predicted from\n"
    "                    what the receiver shows\n"
    "  --no-tone         knot packets never correct the picture's colours (gain and offset per channel)\n"
    "  --view-memory N   views the decoder keeps, 1..64 (default 16): a stored view of the same knots is\n"
    "                    shown again for a few bits instead of sending a new one; recorded in the stream\n"
    "  --view-candidates N  stored views nearest the frame's knot configuration whose warp error the\n"
    "                    encoder measures at each knot packet, 0..64 (default 2; 0: never switch)\n"
    "  --view-ranking nearest|rbf  how those are picked: nearest knot configuration (default) or the\n"
    "                    paper's learned map (a Gaussian RBF network from configurations to views)\n"
    "  --stats FILE      write figures as JSON (frames, duration_s, bytes, kbps, keyframes, ...)\n";

const char* kDecodeHelp =
    "usage: knotcast decode IN.kc -o OUT [--stats FILE.json]\n"
    "Decodes a knotcast stream to OUT.y4m (lossless), OUT.avi (FFV1, lossless) or OUT.mp4 (MPEG-4),\n"
    "with exactly the input's frame count, size and frame rate.\n";

const char* kDemoHelp =
    "usage: knotcast demo [INPUT] [options]\n"
    "Streams INPUT (default: OpenCV's Megamind.avi from opencv-doc) at its frame rate from a sender to a\n"
    "receiver over 127.0.0.1 (real UDP sockets, two threads), writes DIR/side_by_side.mp4\n"
    "(source | rebuilt) and prints a report: bitrate, SSIM and PSNR against the source (FFmpeg's filters,\n"
    "full frame and face), the frozen-first-frame baseline, keyframes, view updates and switches, knots,\n"
    "encode and decode fps, and the network: kbit/s on the wire, loss, concealment, freezes, latency.\n"
    "  --kbps N          target bitrate (default 8)\n"
    "  --knots N, --quality Q, --step S, --packet-interval N, --packet-rate R, --inbetween linear|rbf,\n"
    "  --warp mesh|tps, --no-face, --rd-lambda L, --knot-bits B, --face-weight W, --knot-search N,\n"
    "  --no-history,\n"
    "  --keyframe-codec av1|webp,\n"
    "  --no-view-updates, --no-tone, --view-memory N, --view-candidates N, --view-ranking nearest|rbf\n"
    "                    as for encode (see encode --help)\n"
    "  --impair SPEC, --bundle N  the loopback link's impairment and bundling (see send --help)\n"
    "  --no-net          encode to a file and decode it, without the loopback sender and receiver\n"
    "  --out DIR         where the files go (default knotcast-demo)\n"
    "  --roi x,y,w,h     the face region to judge (default: the face the tracker found)\n"
    "  --json FILE       write the report as JSON too\n";

// What encode, demo and bench take from encode's options (EncodeOptionsFrom).
const std::set<std::string> kEncodeFlags = {"--no-face", "--no-history", "--no-view-updates", "--no-tone"};
const std::set<std::string> kEncodeValueOptions = {
    "--kbps", "--knots", "--quality", "--step", "--packet-interval", "--packet-rate", "--inbetween", "--warp",
    "--keyframe-codec", "--rd-lambda", "--knot-bits", "--face-weight", "--knot-search", "--view-memory", "--view-candidates", "--view-ranking"};

std::set<std::string> With(std::set<std::string> names, std::initializer_list<std::string> more) {
  names.insert(more);
  return names;
}

// The figures' files (--stats, --json), written after the work: a path that
// cannot take them fails before it, not after the main output is made.
bool FiguresPathsOk(const Args& a, std::string* err) {
  for (const char* name : {"--stats", "--json"}) {
    const auto it = a.options.find(name);
    if (it != a.options.end() && !kd::CanCreate(it->second)) {
      *err = "cannot write " + it->second;
      return false;
    }
  }
  return true;
}

bool EncodeOptionsFrom(const Args& a, kd::EncodeOptions* o, std::string* err) {
  o->face = !a.flags.count("--no-face");
  using knotcast::InbetweenKind;
  using knotcast::KeyframeCodec;
  using knotcast::WarpKind;
  if (!ChoiceOption(a, "--keyframe-codec", {{"av1", KeyframeCodec::kAv1}, {"webp", KeyframeCodec::kWebP}},
                    &o->keyframe_codec, err) ||
      !ChoiceOption(a, "--warp", {{"mesh", WarpKind::kMesh}, {"tps", WarpKind::kThinPlateSpline}}, &o->warp, err) ||
      !ChoiceOption(a, "--view-ranking", {{"nearest", knotcast::ViewRanking::kNearest}, {"rbf", knotcast::ViewRanking::kRbf}},
                    &o->view_ranking, err) ||
      !ChoiceOption(a, "--inbetween", {{"linear", InbetweenKind::kLinear}, {"rbf", InbetweenKind::kRbfTime}},
                    &o->inbetween, err, &o->inbetween_given))
    return false;
  if (a.options.count("--packet-rate") && a.options.count("--packet-interval")) {
    *err = "give --packet-rate or --packet-interval, not both";
    return false;
  }
  o->history = !a.flags.count("--no-history");
  o->view_updates = !a.flags.count("--no-view-updates");
  o->tone = !a.flags.count("--no-tone");
  return NumberOption(a, "--kbps", 0, 100000, &o->kbps, err) && NumberOption(a, "--quality", 1, 100, &o->quality, err) &&
         NumberOption(a, "--rd-lambda", 0, 1e6, &o->rd_lambda, err) &&
         NumberOption(a, "--knot-bits", 0, knotcast::kMaxKnotBitsPerFrame, &o->knot_bits, err) &&
         NumberOption(a, "--face-weight", 1, 16, &o->face_weight, err) &&
         NumberOption(a, "--knot-search", 1, knotcast::kMaxKnotSearchPasses, &o->knot_search_passes, err) &&
         NumberOption(a, "--knots", 4, 1024, &o->knots, err) &&
         NumberOption(a, "--packet-interval", 1, 16, &o->packet_interval, err) &&
         NumberOption(a, "--packet-rate", 0.5, 1000, &o->packet_rate, err) &&
         NumberOption(a, "--step", 1, 64, &o->quant_step, err) &&
         NumberOption(a, "--view-memory", 1, 64, &o->view_memory, err) &&
         NumberOption(a, "--view-candidates", 0, 64, &o->view_candidates, err);
}

// Each input opens as a video, before anything is made or said (a suite's
// progress lines), and `roi`, when given, lies inside each picture.
knotcast::Status CheckInputs(const std::vector<std::string>& inputs, const kd::Region& roi) {
  for (const std::string& input : inputs) {
    int width = 320, height = 240;  // the rate-quality suite's synthetic clip
    if (input != kd::kSyntheticInput) {
      auto probe = kd::VideoSource::Open(input);
      if (!probe.ok()) return probe.status();
      width = probe.value()->width(), height = probe.value()->height();
    }
    if (!roi.whole() && (roi.x + roi.width > width || roi.y + roi.height > height))
      return knotcast::InvalidArgument("--roi " + std::to_string(roi.x) + "," + std::to_string(roi.y) + "," +
                                       std::to_string(roi.width) + "," + std::to_string(roi.height) + " is not inside " +
                                       input + "'s " + std::to_string(width) + "x" + std::to_string(height) + " picture");
  }
  return knotcast::Status::Ok();
}

int Encode(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2, With(kEncodeValueOptions, {"-o", "--stats"}), kEncodeFlags, &a, &err))
    return Fail(err);
  if (a.flags.count("help")) return std::fputs(kEncodeHelp, stdout), 0;
  if (a.positional.size() != 1 || !a.options.count("-o")) return Fail("encode needs INPUT and -o OUT.kc (see --help)");
  if (!FiguresPathsOk(a, &err)) return Fail(err);
  const std::string& out = a.options["-o"];
  if (out.size() < 4 || strcasecmp(out.c_str() + out.size() - 3, ".kc") != 0 || out[out.size() - 4] == '/')
    return Fail("output " + out + " must end in .kc");
  kd::EncodeOptions o;
  if (!EncodeOptionsFrom(a, &o, &err)) return Fail(err);
  if (SameFile(a.positional[0], a.options["-o"])) return Fail("output " + a.options["-o"] + " is the input");
  auto st = kd::EncodeFile(a.positional[0], a.options["-o"], o);
  if (!st.ok()) return Fail(st.status());
  if (!st->warning.empty()) std::fprintf(stderr, "knotcast: note: %s\n", st->warning.c_str());
  if (a.options.count("--stats")) {
    auto s = kd::WriteTextFile(a.options["--stats"], st->Json().str());
    if (!s.ok()) return Fail(s);
  }
  std::printf("%zu frames, %.2f kbit/s, %zu keyframes, %zu knots, %.0f fps\n", st->frames, st->kbps(), st->keyframes,
              st->knots, st->codec_seconds > 0 ? st->frames / st->codec_seconds : 0.0);
  return 0;
}

int Decode(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2, {"-o", "--stats"}, {}, &a, &err)) return Fail(err);
  if (a.flags.count("help")) return std::fputs(kDecodeHelp, stdout), 0;
  if (a.positional.size() != 1 || !a.options.count("-o")) return Fail("decode needs IN.kc and -o OUT (see --help)");
  if (!FiguresPathsOk(a, &err)) return Fail(err);
  if (SameFile(a.positional[0], a.options["-o"])) return Fail("output " + a.options["-o"] + " is the input");
  auto st = kd::DecodeFile(a.positional[0], a.options["-o"]);
  if (!st.ok()) return Fail(st.status());
  if (a.options.count("--stats")) {
    auto s = kd::WriteTextFile(a.options["--stats"], st->Json().str());
    if (!s.ok()) return Fail(s);
  }
  std::printf("%zu frames, %.0f fps\n", st->frames, st->codec_seconds > 0 ? st->frames / st->codec_seconds : 0.0);
  return 0;
}

// Writes source | rebuilt side by side, and the frozen-first-frame baseline.
knotcast::Status WriteComparisons(const std::string& input, const std::string& decoded, const std::string& side,
                                  const std::string& frozen) {
  auto src = kd::VideoSource::Open(input);
  if (!src.ok()) return src.status();
  auto dec = kd::VideoSource::Open(decoded);
  if (!dec.ok()) return dec.status();
  const int w = src.value()->width(), h = src.value()->height();
  auto sbs = kd::VideoSink::Create(side, 2 * w, h, src.value()->fps_num(), src.value()->fps_den());
  if (!sbs.ok()) return sbs.status();
  auto frz = kd::VideoSink::Create(frozen, w, h, src.value()->fps_num(), src.value()->fps_den());
  if (!frz.ok()) return frz.status();
  cv::Mat a, b, both, first;
  while (src.value()->Read(&a) && dec.value()->Read(&b)) {
    if (first.empty()) first = a.clone();
    cv::hconcat(a, b, both);
    KNOTCAST_RETURN_IF_ERROR(sbs.value()->Write(both));
    KNOTCAST_RETURN_IF_ERROR(frz.value()->Write(first));
  }
  KNOTCAST_RETURN_IF_ERROR(sbs.value()->Close());
  return frz.value()->Close();
}

// HOST:PORT, the port 1..65535.
bool ParseHostPort(const std::string& s, std::string* host, int* port) {
  const size_t colon = s.rfind(':');
  if (colon == std::string::npos || colon == 0) return false;
  *host = s.substr(0, colon);
  if (host->size() > 2 && host->front() == '[' && host->back() == ']') *host = host->substr(1, host->size() - 2);
  double p;
  if (!ToNumber(s.substr(colon + 1), 1, 65535, &p) || p != std::floor(p)) return false;
  *port = int(p);
  return true;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(q * (v.size() - 1) + 0.5))];
}

kd::JsonObject NetJson(const knotcast::net::ReceiverStats& r) {
  kd::JsonObject j;
  j.Add("frames", double(r.frames)).Add("concealed", double(r.concealed)).Add("datagrams", double(r.datagrams))
      .Add("dropped", double(r.dropped)).Add("duplicates", double(r.duplicates)).Add("reordered", double(r.reordered))
      .Add("decode_errors", double(r.decode_errors)).Add("keyframe_requests", double(r.keyframe_requests))
      .Add("refresh_requests", double(r.refresh_requests)).Add("nacks", double(r.nacks))
      .Add("latency_p50_ms", 1000 * Percentile(r.latencies_s, 0.5)).Add("latency_p99_ms", 1000 * Percentile(r.latencies_s, 0.99))
      .Add("longest_freeze_s", r.longest_freeze_s).Add("rejected", double(r.rejected)).Add("replayed", double(r.replayed))
      .Add("unbound", double(r.unbound)).Add("ended_by_silence", r.ended_by_silence ? 1.0 : 0.0);
  return j;
}

int Send(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2, With(kEncodeValueOptions, {"--to", "--impair", "--json", "--bundle", "--key"}),
             With(kEncodeFlags, {"--fixed-rate"}), &a, &err))
    return Fail(err);
  if (a.flags.count("help")) return std::fputs(kSendHelp, stdout), 0;
  if (a.positional.size() != 1) return Fail("send takes one INPUT (see --help)");
  if (!a.options.count("--to")) return Fail("send needs --to HOST:PORT");
  if (!FiguresPathsOk(a, &err)) return Fail(err);
  knotcast::net::SenderConfig sc;
  if (a.options.count("--key")) {
    auto key = knotcast::net::ReadSealKey(a.options["--key"]);
    if (!key.ok()) return Fail(key.status());
    sc.key = std::move(key).value();
  }
  if (!ParseHostPort(a.options["--to"], &sc.host, &sc.port)) return Fail("--to must be HOST:PORT with a port 1..65535");
  if (a.options.count("--impair")) {
    auto imp = knotcast::net::ParseImpairment(a.options["--impair"]);
    if (!imp.ok()) return Fail(imp.status());
    sc.impairment = imp.value();
  }
  kd::EncodeOptions o;
  if (!EncodeOptionsFrom(a, &o, &err) || !NumberOption(a, "--bundle", 1, 16, &sc.bundle, &err)) return Fail(err);
  auto r = kd::SendFile(a.positional[0], sc, o, "", !a.flags.count("--fixed-rate"));
  if (!r.ok()) return Fail(r.status());
  std::printf("sent %zu frames: %.2f kbit/s of codec payload, %.2f kbit/s on the wire (UDP/IP included), %llu datagrams, "
              "%llu lost to the impairment, %llu resent; requests: %llu keyframe, %llu refresh\n",
              r->encode.frames, r->encode.kbps(), r->wire_kbps, (unsigned long long)r->net.datagrams,
              (unsigned long long)r->net.impaired_lost, (unsigned long long)r->net.retransmitted,
              (unsigned long long)r->net.keyframe_requests, (unsigned long long)r->net.refresh_requests);
  if (r->rate_changes > 0)
    std::printf("rate followed the link: %u changes of target, the lowest %.2f kbit/s\n", r->rate_changes,
                r->lowest_kbps);
  if (sc.impairment.tamper > 0 || !sc.key.empty())
    std::printf("sealed: %s; %llu datagrams changed on the way, %llu feedback datagrams rejected\n",
                sc.key.empty() ? "no (in the clear)" : "yes", (unsigned long long)r->net.tampered,
                (unsigned long long)r->net.rejected);
  if (a.options.count("--json")) {
    kd::JsonObject j;
    j.Add("frames", double(r->encode.frames)).Add("kbps", r->encode.kbps()).Add("wire_kbps", r->wire_kbps)
        .Add("datagrams", double(r->net.datagrams)).Add("impaired_lost", double(r->net.impaired_lost))
        .Add("retransmitted", double(r->net.retransmitted)).Add("keyframe_requests", double(r->net.keyframe_requests))
        .Add("refresh_requests", double(r->net.refresh_requests)).Add("tampered", double(r->net.tampered))
        .Add("rejected", double(r->net.rejected)).Add("rate_changes", double(r->rate_changes))
        .Add("lowest_kbps", r->lowest_kbps);
    auto s = kd::WriteTextFile(a.options["--json"], j.str());
    if (!s.ok()) return Fail(s);
  }
  return 0;
}

int Keygen(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2, {"-o"}, {}, &a, &err)) return Fail(err);
  if (a.flags.count("help"))
    return std::fputs("usage: knotcast keygen -o FILE\nWrites a new random 32-byte key for send/recv --key, with file mode "
                      "0600; never overwrites a file.\n",
                      stdout),
           0;
  if (!a.positional.empty() || !a.options.count("-o")) return Fail("keygen needs -o FILE and nothing else");
  const knotcast::Status st = knotcast::net::WriteNewSealKey(a.options["-o"]);
  if (!st.ok()) return Fail(st);
  std::printf("wrote a 32-byte key to %s (mode 0600)\n", a.options["-o"].c_str());
  return 0;
}

int Recv(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2, {"--listen", "-o", "--json", "--avatar", "--key"}, {"--show", "--stdin"}, &a, &err))
    return Fail(err);
  if (a.flags.count("help")) return std::fputs(kRecvHelp, stdout), 0;
  if (!a.positional.empty()) return Fail("recv takes no INPUT (see --help)");
  if (!a.options.count("-o")) return Fail("recv needs -o OUT");
  if (!FiguresPathsOk(a, &err)) return Fail(err);
  const std::string out = a.options["-o"];
  std::optional<kd::AvatarDriver> avatar;
  if (a.options.count("--avatar")) {
    auto picture = kd::LoadPicture(a.options["--avatar"]);
    if (!picture.ok()) return Fail(picture.status());
    auto driver = kd::AvatarDriver::Create(*picture, knotcast::DeformationMode::kScaleModulated, kd::kRetargetSmoothing);
    if (!driver.ok()) return Fail(driver.status());
    avatar = std::move(driver).value();
  }
  kd::AvatarDriver* avatar_ptr = avatar ? &*avatar : nullptr;
  auto avatar_note = [&] {
    if (!avatar) return;
    std::printf("avatar: %llu frames driven by the stream's knots, %llu shown still, %llu correspondences found%s%s\n",
                (unsigned long long)avatar->frames_driven(), (unsigned long long)avatar->frames_still(),
                (unsigned long long)avatar->matches(), avatar->last_problem().empty() ? "" : "; last problem: ",
                avatar->last_problem().c_str());
  };
  if (a.flags.count("--stdin")) {
    if (a.options.count("--listen")) return Fail("give --listen or --stdin, not both");
    if (a.options.count("--key")) return Fail("--key is for --listen (a .kc file is not sealed)");
    // The packets of a .kc file, through the decoder the network path uses.
    char tmp[] = "/tmp/knotcast_stdin_XXXXXX";
    const int fd = mkstemp(tmp);
    if (fd < 0) return Fail("cannot make a temporary file");
    kd::AddTemporary(tmp);
    std::vector<char> buf(1 << 16);
    ssize_t n;
    bool ok = true;
    while ((n = read(0, buf.data(), buf.size())) > 0) ok = ok && write(fd, buf.data(), size_t(n)) == n;
    close(fd);
    auto ds = ok ? kd::DecodeFile(tmp, out, avatar_ptr)
                 : knotcast::Result<kd::DecodeStats>(knotcast::IoError("cannot read stdin"));
    unlink(tmp);
    kd::ForgetTemporary(tmp);
    if (!ds.ok()) return Fail(ds.status());
    std::printf("received %zu frames from stdin\n", ds->frames);
    avatar_note();
    if (a.options.count("--json")) {
      auto w = kd::WriteTextFile(a.options["--json"], ds->Json().str());
      if (!w.ok()) return Fail(w);
    }
    return 0;
  }
  knotcast::net::ReceiverConfig rc;
  if (!NumberOption(a, "--listen", 1, 65535, &rc.port, &err)) return Fail(err);
  if (a.options.count("--key")) {
    auto key = knotcast::net::ReadSealKey(a.options["--key"]);
    if (!key.ok()) return Fail(key.status());
    rc.key = std::move(key).value();
  }
  if (!a.options.count("--listen")) return Fail("recv needs --listen PORT or --stdin");
  auto r = kd::ReceiveToFile(rc, out, a.flags.count("--show") > 0, nullptr, nullptr, avatar_ptr);
  if (!r.ok()) return Fail(r.status());
  const auto& s = r->net;
  std::printf("received %llu frames (%llu concealed), %llu datagrams, %llu dropped; latency p50 %.1f ms p99 %.1f ms; "
              "longest freeze %.2f s\n",
              (unsigned long long)s.frames, (unsigned long long)s.concealed, (unsigned long long)s.datagrams,
              (unsigned long long)s.dropped, 1000 * Percentile(s.latencies_s, 0.5), 1000 * Percentile(s.latencies_s, 0.99),
              s.longest_freeze_s);
  if (!rc.key.empty())
    std::printf("sealed: %llu datagrams rejected (%llu of them replays); %llu authentic but not for this session "
                "(not taken)\n",
                (unsigned long long)s.rejected, (unsigned long long)s.replayed, (unsigned long long)s.unbound);
  if (s.ended_by_silence)
    std::fprintf(stderr, "knotcast: note: the sender's end was not heard; the stream ended by %.0f s of silence, "
                 "and frames sent after the last one heard of are missing\n", rc.idle_timeout_s);
  avatar_note();
  if (a.options.count("--json")) {
    auto w = kd::WriteTextFile(a.options["--json"], NetJson(s).str());
    if (!w.ok()) return Fail(w);
  }
  return 0;
}

int Demo(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2, With(kEncodeValueOptions, {"--out", "--roi", "--json", "--impair", "--bundle"}),
             With(kEncodeFlags, {"--no-net"}), &a, &err))
    return Fail(err);
  if (a.flags.count("help")) return std::fputs(kDemoHelp, stdout), 0;
  if (!FiguresPathsOk(a, &err)) return Fail(err);
  const bool net = !a.flags.count("--no-net");
  knotcast::net::SenderConfig sc;
  if (a.options.count("--impair")) {
    if (!net) return Fail("--impair needs the loopback link: drop --no-net");
    auto imp = knotcast::net::ParseImpairment(a.options["--impair"]);
    if (!imp.ok()) return Fail(imp.status());
    sc.impairment = imp.value();
  }
  if (!NumberOption(a, "--bundle", 1, 16, &sc.bundle, &err)) return Fail(err);
  if (a.positional.size() > 1) return Fail("demo takes at most one INPUT (see --help)");
  const std::string input = a.positional.empty() ? kDefaultClip : a.positional[0];
  kd::EncodeOptions o;
  if (!EncodeOptionsFrom(a, &o, &err)) return Fail(err);
  kd::Region roi;
  if (a.options.count("--roi") && !kd::ParseRegion(a.options["--roi"], &roi)) return Fail("--roi must be x,y,w,h");
  const std::string dir = a.options.count("--out") ? a.options["--out"] : "knotcast-demo";
  if (auto s = CheckInputs({input}, roi); !s.ok()) return Fail(s);  // before making anything
  if (mkdir(dir.c_str(), 0755) != 0 && errno != EEXIST) return Fail("cannot create " + dir);
  const std::string kc = dir + "/demo.kc", dec = dir + "/decoded.y4m", side = dir + "/side_by_side.mp4",
                    frozen = dir + "/frozen.y4m", file_dec = dir + "/decoded_from_file.y4m";

  std::printf("knotcast demo: %s at %.1f kbit/s%s\n", input.c_str(), o.kbps,
              net ? ", streamed over 127.0.0.1 in real time" : "");
  knotcast::Result<kd::EncodeStats> es = kd::EncodeStats();
  knotcast::Result<kd::DecodeStats> ds = kd::DecodeStats();
  kd::SendResult sent;
  kd::ReceiveResult got;
  kd::Agreement agree;
  if (net) {
    // The receiver on its own thread, on a free port; the sender here.
    std::atomic<int> port{0};
    std::atomic<bool> stop{false};
    knotcast::Result<kd::ReceiveResult> received = knotcast::IoError("receiver did not run");
    knotcast::net::ReceiverConfig rc;
    std::atomic<bool> receiver_done{false};
    std::thread receiver([&] {
      received = kd::ReceiveToFile(rc, dec, false, &port, &stop);
      receiver_done = true;
    });
    while (port.load() == 0 && !receiver_done.load()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    sc.port = port.load();
    auto s = sc.port > 0 ? kd::SendFile(input, sc, o, kc) : knotcast::Result<kd::SendResult>(knotcast::IoError("no port"));
    if (!s.ok()) stop = true;
    receiver.join();
    if (!s.ok()) return Fail(s.status());
    if (!received.ok()) return Fail(received.status());
    sent = s.value();
    got = received.value();
    es = sent.encode;
    // The same stream decoded from its file: what the network output should equal.
    auto fd = kd::DecodeFile(kc, file_dec);
    if (!fd.ok()) return Fail(fd.status());
    ds = fd.value();
    auto g = kd::CompareVideos(file_dec, dec);
    if (!g.ok()) return Fail(g.status());
    agree = g.value();
  } else {
    es = kd::EncodeFile(input, kc, o);
    if (!es.ok()) return Fail(es.status());
    ds = kd::DecodeFile(kc, dec);
    if (!ds.ok()) return Fail(ds.status());
  }
  if (!es->warning.empty()) std::printf("note: %s\n", es->warning.c_str());
  auto cs = WriteComparisons(input, dec, side, frozen);
  if (!cs.ok()) return Fail(cs);
  if (roi.whole()) roi = kd::FaceRegion(es->face.x, es->face.y, es->face.width, es->face.height, es->width, es->height);
  auto full = kd::MeasureQuality(input, dec);
  if (!full.ok()) return Fail(full.status());
  auto frozen_full = kd::MeasureQuality(input, frozen);
  if (!frozen_full.ok()) return Fail(frozen_full.status());
  kd::Quality face{}, frozen_face{};
  if (!roi.whole()) {
    auto f = kd::MeasureQuality(input, dec, roi);
    if (!f.ok()) return Fail(f.status());
    auto ff = kd::MeasureQuality(input, frozen, roi);
    if (!ff.ok()) return Fail(ff.status());
    face = f.value();
    frozen_face = ff.value();
  }
  const double enc_fps = es->codec_seconds > 0 ? es->frames / es->codec_seconds : 0;
  const double dec_fps = ds->codec_seconds > 0 ? ds->frames / ds->codec_seconds : 0;
  std::printf("  frames          %zu (%dx%d, %.3f fps, %.2f s)\n", es->frames, es->width, es->height,
              double(es->fps_num) / es->fps_den, es->duration_s);
  std::printf("  bitrate         %.2f kbit/s (%llu bytes; keyframes %llu B, view updates %llu B, parameters %llu B = "
              "%.1f bits/frame)\n",
              es->kbps(), static_cast<unsigned long long>(es->bytes), static_cast<unsigned long long>(es->keyframe_bytes),
              static_cast<unsigned long long>(es->update_bytes), static_cast<unsigned long long>(es->param_bytes),
              es->param_frames() ? es->param_bytes * 8.0 / es->param_frames() : 0.0);
  std::printf("  keyframes       %zu, view updates %zu, view switches %zu (%zu views reused)\n"
              "  knots           %zu (border included)\n",
              es->keyframes, es->updates, es->switches, es->views_reused, es->knots);
  std::printf("  full frame      SSIM %.4f  PSNR %.2f dB   (frozen first frame: SSIM %.4f  PSNR %.2f dB)\n", full->ssim,
              full->psnr, frozen_full->ssim, frozen_full->psnr);
  if (!roi.whole())
    std::printf("  face %d,%d,%dx%d SSIM %.4f  PSNR %.2f dB   (frozen first frame: SSIM %.4f  PSNR %.2f dB)\n", roi.x, roi.y,
                roi.width, roi.height, face.ssim, face.psnr, frozen_face.ssim, frozen_face.psnr);
  else
    std::printf("  face            none found (give --roi x,y,w,h)\n");
  std::printf("  speed           encode %.0f fps, decode %.0f fps (one thread, codec only)\n", enc_fps, dec_fps);
  if (net) {
    const auto& r = got.net;
    const double sent_total = double(sent.net.datagrams + sent.net.impaired_lost);
    std::printf("  network         %.2f kbit/s on the wire (UDP/IP included), %llu datagrams, %.1f %% lost, %llu resent\n",
                sent.wire_kbps, (unsigned long long)sent.net.datagrams,
                sent_total > 0 ? 100.0 * sent.net.impaired_lost / sent_total : 0.0, (unsigned long long)sent.net.retransmitted);
    std::printf("  receiver        %llu frames, %llu concealed, longest freeze %.2f s; requests %llu keyframe, %llu refresh;"
                " added latency p50 %.1f ms, p99 %.1f ms\n",
                (unsigned long long)r.frames, (unsigned long long)r.concealed, r.longest_freeze_s,
                (unsigned long long)r.keyframe_requests, (unsigned long long)r.refresh_requests,
                1000 * Percentile(r.latencies_s, 0.5), 1000 * Percentile(r.latencies_s, 0.99));
    size_t longest = 0;
    for (size_t run : agree.unequal_runs) longest = std::max(longest, run);
    const double frame_s = double(es->fps_den) / std::max(1u, es->fps_num);
    const size_t recovery = kd::LongestRecovery(agree, sent.net.lost_frames);
    std::printf("  against file    %zu of %zu frames equal to decoding %s; longest run of differing frames %zu (%.2f s);\n"
                "                  correct again at most %zu frames (%.2f s) after the last frame whose datagram was lost\n",
                agree.equal, agree.frames, kc.c_str(), longest, longest * frame_s, recovery, recovery * frame_s);
  }
  std::printf("  output          %s (source | rebuilt), %s\n", side.c_str(), dec.c_str());

  if (a.options.count("--json")) {
    kd::JsonObject j;
    j.Add("input", input).Add("encode", es->Json()).Add("decode_fps", dec_fps).Add("encode_fps", enc_fps);
    if (net) {
      kd::JsonObject n = NetJson(got.net);
      n.Add("wire_kbps", sent.wire_kbps).Add("sent_datagrams", double(sent.net.datagrams))
          .Add("impaired_lost", double(sent.net.impaired_lost)).Add("retransmitted", double(sent.net.retransmitted))
          .Add("frames_equal_to_file", double(agree.equal)).Add("frames_compared", double(agree.frames))
          .Add("longest_differing_run", double(agree.longest_unequal_run))
          .Add("longest_recovery_frames", double(kd::LongestRecovery(agree, sent.net.lost_frames)));
      j.Add("network", n);
    }
    j.Add("ssim", full->ssim).Add("psnr", full->psnr).Add("frozen_ssim", frozen_full->ssim).Add("frozen_psnr", frozen_full->psnr);
    if (!roi.whole()) {
      kd::JsonObject r;
      r.Add("x", roi.x).Add("y", roi.y).Add("width", roi.width).Add("height", roi.height);
      j.Add("roi", r).Add("face_ssim", face.ssim).Add("face_psnr", face.psnr);
      j.Add("frozen_face_ssim", frozen_face.ssim).Add("frozen_face_psnr", frozen_face.psnr);
    }
    auto s = kd::WriteTextFile(a.options["--json"], j.str());
    if (!s.ok()) return Fail(s);
  }
  return 0;
}

}  // namespace

// A comma-separated list of rates, each in (0, 10000].
bool ParseRates(const std::string& list, std::vector<double>* out) {
  out->clear();
  size_t start = 0;
  while (start <= list.size()) {
    const size_t comma = std::min(list.find(',', start), list.size());
    double v;
    if (!ToNumber(list.substr(start, comma - start), 0.01, 10000, &v)) return false;
    out->push_back(v);
    start = comma + 1;
  }
  return !out->empty() && out->size() <= 32;
}

std::function<void(const std::string&)> ProgressLine() {
  const bool tty = isatty(fileno(stderr));
  return [tty](const std::string& line) {
    if (tty) std::fprintf(stderr, "\r\033[K%s", line.c_str());
    else std::fprintf(stderr, "%s\n", line.c_str());
  };
}

int BenchRateQuality(Args& a) {
  kd::RateQualityConfig c;
  std::string err;
  if (a.options.count("--kbps") && !ParseRates(a.options["--kbps"], &c.kbps))
    return Fail("--kbps must be a list of rates in 0.01..10000 kbit/s, like 4,8,16");
  a.options.erase("--kbps");
  if (a.options.count("--codecs") && !kd::ParseCodecs(a.options["--codecs"], &c.codecs, &err)) return Fail(err);
  if (a.options.count("--roi") && !kd::ParseRegion(a.options["--roi"], &c.roi)) return Fail("--roi must be x,y,w,h");
  if (!NumberOption(a, "--frames", 2, 1e7, &c.max_frames, &err) ||
      !NumberOption(a, "--max-points", 2, 30, &c.max_codec_points, &err))
    return Fail(err);
  if (!EncodeOptionsFrom(a, &c.knotcast, &err)) return Fail(err);
  c.inputs = a.positional;
  if (c.inputs.empty()) c.inputs = {kDefaultClip, kSecondClip, kd::kSyntheticInput};
  if (auto s = CheckInputs(c.inputs, c.roi); !s.ok()) return Fail(s);
  c.out_dir = a.options.count("--out") ? a.options["--out"] : "knotcast-bench";
  c.keep_streams = a.flags.count("--keep") > 0;
  c.progress = ProgressLine();
  auto r = kd::RunRateQuality(c);
  if (isatty(fileno(stderr))) std::fprintf(stderr, "\r\033[K");
  if (!r.ok()) return Fail(r.status());
  for (const kd::ClipResult& clip : r.value()) {
    std::printf("%s:", clip.input.c_str());
    for (const kd::CodecCurve& k : clip.classical) {
      auto bd = kd::BdRate(k.Curve(false, false), clip.knotcast.Curve(false, false));
      if (bd.ok()) std::printf("  BD-rate vs %s %+.1f %%", k.codec.c_str(), bd.value());
      else std::printf("  BD-rate vs %s n/a", k.codec.c_str());
    }
    std::printf("\n");
  }
  std::printf("report: %s/report.md, %s/report.json, %s/rd.png\n", c.out_dir.c_str(), c.out_dir.c_str(),
              c.out_dir.c_str());
  return 0;
}

// "320x180,640x360,..."
bool ParseSizes(const std::string& list, std::vector<std::pair<int, int>>* out) {
  out->clear();
  size_t start = 0;
  while (start <= list.size()) {
    const size_t comma = std::min(list.find(',', start), list.size());
    int w = 0, h = 0;
    char tail;
    const std::string item = list.substr(start, comma - start);
    // Digits either side of one x (sscanf's %d also takes signs and blanks).
    if (item.find_first_not_of("0123456789x") != std::string::npos || item.size() > 11) return false;
    if (std::sscanf(item.c_str(), "%dx%d%c", &w, &h, &tail) != 2 || w < 64 || h < 64 ||
        w > 4096 || h > 4096)
      return false;
    out->emplace_back(w & ~1, h & ~1);
    start = comma + 1;
  }
  return !out->empty() && out->size() <= 16;
}

int BenchScaling(Args& a) {
  kd::ScalingConfig c;
  std::string err;
  if (!NumberOption(a, "--kbps", 0.5, 10000, &c.kbps, &err) || !NumberOption(a, "--frames", 2, 1e7, &c.max_frames, &err))
    return Fail(err);
  a.options.erase("--kbps");
  if (a.options.count("--sizes") && !ParseSizes(a.options["--sizes"], &c.sizes))
    return Fail("--sizes must be a list like 320x180,640x360, each side 64..4096");
  if (!EncodeOptionsFrom(a, &c.knotcast, &err)) return Fail(err);
  if (a.positional.size() > 1) return Fail("the scaling suite takes one input");
  c.input = a.positional.empty() ? kDefaultClip : a.positional[0];
  if (auto s = CheckInputs({c.input}, {}); !s.ok()) return Fail(s);
  c.out_dir = a.options.count("--out") ? a.options["--out"] : "knotcast-bench";
  c.progress = ProgressLine();
  auto r = kd::RunScaling(c);
  if (isatty(fileno(stderr))) std::fprintf(stderr, "\r\033[K");
  if (!r.ok()) return Fail(r.status());
  for (const kd::ScalingRow& row : r.value()) {
    std::printf("%dx%d: knotcast %.2f kbit/s SSIM %.4f; x264 needs ", row.width, row.height, row.knotcast.kbps,
                row.knotcast.full.ssim);
    if (row.x264_kbps.ok()) std::printf("%.2f kbit/s at that size", row.x264_kbps.value());
    else std::printf("more than its floor %.2f kbit/s at that size", row.x264_floor_kbps);
    if (row.x264_any_size_kbps.ok()) std::printf(", %.2f at any size/rate", row.x264_any_size_kbps.value());
    std::printf("\n");
  }
  std::printf("report: %s/scaling.md, %s/scaling.json, %s/scaling.png\n", c.out_dir.c_str(), c.out_dir.c_str(),
              c.out_dir.c_str());
  return 0;
}

int BenchSpeed(Args& a) {
  kd::SpeedConfig c;
  std::string err;
  if (!NumberOption(a, "--kbps", 0.5, 10000, &c.kbps, &err) || !NumberOption(a, "--frames", 2, 1e7, &c.max_frames, &err) ||
      !NumberOption(a, "--repeats", 1, 15, &c.repeats, &err))
    return Fail(err);
  if (a.positional.size() > 1) return Fail("the speed suite takes one input");
  c.input = a.positional.empty() ? kDefaultClip : a.positional[0];
  if (auto s = CheckInputs({c.input}, {}); !s.ok()) return Fail(s);
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return Fail("cannot find the knotcast program's own path");
  c.knotcast_program = self.string();
  c.benchmark_program = (self.parent_path() / "knotcast_bench").string();
  char dir_template[] = "/tmp/knotcast-speed-XXXXXX";
  if (!mkdtemp(dir_template)) return Fail("cannot create a temporary directory");
  c.work_dir = dir_template;
  c.progress = ProgressLine();
  auto r = kd::RunSpeed(c);
  if (isatty(fileno(stderr))) std::fprintf(stderr, "\r\033[K");
  std::filesystem::remove_all(c.work_dir, ec);
  if (!r.ok()) return Fail(r.status());
  if (a.flags.count("--json")) {
    std::printf("%s\n", r->Json().c_str());
    return 0;
  }
  std::printf("%zu frames of %dx%d, one thread each, whole processes, median of %d runs:\n", r->frames, r->width,
              r->height, c.repeats);
  auto verdict = [](double ratio, double goal) {
    char b[96];
    if (ratio >= goal) std::snprintf(b, sizeof b, "goal >= %.1fx met", goal);
    else std::snprintf(b, sizeof b, "goal >= %.1fx NOT met: %.0f %% short", goal, 100 * (1 - ratio / goal));
    return std::string(b);
  };
  std::printf("  encode: knotcast %.1f fps (%.2f kbit/s), x264 ultrafast/zerolatency %.1f fps (crf %d, %.1f kbit/s): "
              "%.2fx (%s)\n",
              r->knotcast_encode_fps, r->knotcast_kbps, r->x264_encode_fps, c.x264_crf, r->x264_kbps, r->encode_ratio(),
              verdict(r->encode_ratio(), kd::SpeedResult::kEncodeGoal).c_str());
  std::printf("  decode: knotcast %.1f fps, FFmpeg H.264 %.1f fps: %.2fx (%s)\n", r->knotcast_decode_fps,
              r->h264_decode_fps, r->decode_ratio(), verdict(r->decode_ratio(), kd::SpeedResult::kDecodeGoal).c_str());
  if (!r->benchmark_note.empty()) std::printf("  Google Benchmark: %s\n", r->benchmark_note.c_str());
  else std::printf("  Google Benchmark: knotcast_bench ran (use --json for its figures)\n");
  return 0;
}

// A directory for a suite's temporary files, removed with everything in it.
class TempDir {
 public:
  TempDir() {
    std::string t = (std::filesystem::temp_directory_path() / "knotcast-XXXXXX").string();
    if (mkdtemp(t.data())) path_ = t;
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

int BenchParams(Args& a) {
  std::string err;
  kd::ParamsConfig c;
  c.options.knots = 64;
  if (!EncodeOptionsFrom(a, &c.options, &err)) return Fail(err);
  if (a.options.count("--roi") && !kd::ParseRegion(a.options["--roi"], &c.roi)) return Fail("--roi must be x,y,w,h");
  std::vector<std::string> inputs = a.positional;
  if (inputs.empty()) inputs.push_back(kDefaultClip);
  if (auto s = CheckInputs(inputs, c.roi); !s.ok()) return Fail(s);
  TempDir dir;
  if (dir.path().empty()) return Fail("cannot create a temporary directory");
  c.work_dir = dir.path();
  std::vector<kd::JsonObject> rows;
  const bool json = a.flags.count("--json");
  for (const std::string& input : inputs) {
    c.input = input;
    auto r = kd::RunParams(c);
    if (!r.ok()) return Fail(input + ": " + r.status().message());
    const kd::ParamsCoding& g = r->given;
    if (!json) {
      std::printf("%s: %zu frames, %zu knots at most, %.1f on average (border included), %.1f parameter bits/frame "
                  "(%.1f a packet, %.1f packets/s), %.2f kbit/s of %.2f; SSIM %.4f",
                  input.c_str(), g.frames, g.knots, g.mean_knots, g.param_bits_per_frame, g.param_bits_per_packet,
                  g.packets_per_second, g.param_kbps, g.kbps, g.ssim);
      if (!r->roi.whole()) std::printf(" / face %.4f (%d,%d,%dx%d)", g.face_ssim, r->roi.x, r->roi.y, r->roi.width, r->roi.height);
      std::printf("\n");
      for (const kd::ParamsPrecision& p : r->precisions)
        std::printf("  step %d, lambda %g, knot bits %g, packet rate %g: %.1f bits/frame, SSIM %.4f / %.4f; simple coder %.1f bits/frame, SSIM "
                    "%.4f / %.4f: %.2f of its bits, %s\n",
                    p.knotcast.step, p.knotcast.rd_lambda, p.knotcast.knot_bits, p.knotcast.packet_rate,
                    p.knotcast.param_bits_per_frame, p.knotcast.ssim,
                    p.knotcast.face_ssim, p.simple.param_bits_per_frame, p.simple.ssim, p.simple.face_ssim, p.bit_ratio(),
                    p.no_ssim_loss() ? "no SSIM lost" : "SSIM lost");
    }
    rows.push_back(r->Json());
  }
  if (json) {
    kd::JsonObject j;
    j.Add("suite", "params").Add("results", rows);
    std::printf("%s\n", j.str().c_str());
  }
  return 0;
}

int BenchAnimation(Args& a) {
  int every = 4;
  size_t frames = 0;
  std::string err;
  if (!NumberOption(a, "--every", 2, 1000, &every, &err) || !NumberOption(a, "--frames", 0, 1e7, &frames, &err))
    return Fail(err);
  if (a.options.count("--out") || a.options.count("--examples"))
    return Fail("the animation suite takes --every and --frames only");
  std::vector<std::string> clips = a.positional;
  if (clips.empty()) clips = {kDefaultClip, kSecondClip};
  const bool json = a.flags.count("--json") > 0;
  auto multi = kd::RunMultiD();
  if (!multi.ok()) return Fail(multi.status());
  TempDir work;
  if (work.path().empty()) return Fail("cannot make a temporary directory");
  std::vector<kd::InbetweenResult> inb;
  for (const auto& clip : clips) {
    auto r = kd::RunInbetween(clip, every, size_t(frames), work.path(), knotcast::KnotMapSettings{});
    if (!r.ok()) return Fail(clip + ": " + r.status().message());
    inb.push_back(*r);
  }
  auto retarget = kd::RunRetargetAccuracy(clips[0]);
  if (!retarget.ok()) return Fail(clips[0] + ": " + retarget.status().message());
  if (json) {
    std::vector<kd::JsonObject> m, i;
    for (const auto& r : *multi) m.push_back(kd::ToJson(r));
    for (const auto& r : inb) i.push_back(kd::ToJson(r));
    std::printf("%s\n", kd::JsonObject()
                            .Add("multi_d", m)
                            .Add("inbetween_every", double(every))
                            .Add("inbetween", i)
                            .Add("retarget", kd::ToJson(*retarget))
                            .str()
                            .c_str());
    return 0;
  }
  std::printf("Multi-D in-betweening: synthetic head, 5 examples (rotation 0-60 deg x expression 0-1),\n"
              "error at the 116 unseen points of an 11 x 11 grid (head %.0f px tall)\n", kd::HeadExampleParams().size() ? 200.0 : 0.0);
  std::printf("  %-22s %-8s %10s %10s %10s\n", "kernel", "network", "mean px", "max px", "mean %");
  for (const auto& r : *multi)
    std::printf("  %-22s %-8s %10.3f %10.3f %10.3f\n", r.kernel.c_str(), r.network.c_str(), r.mean_error_px, r.max_error_px,
                r.mean_error_pct);
  std::printf("1-D in-betweening: every %d-th tracked frame a key\n", every);
  for (const auto& r : inb)
    std::printf("  %s: %zu in-betweens of %zu knots from %zu keys: knot error median %.3f px, p90 %.3f px;\n"
                "    SSIM %.4f (PSNR %.2f dB); last key held %.4f (%.2f dB); cross-fade %.4f\n",
                r.clip.c_str(), r.inbetweens, r.knots, r.keys, r.median_error_px, r.p90_error_px, r.ssim, r.psnr,
                r.ssim_hold, r.psnr_hold, r.ssim_fade);
  const auto& t = *retarget;
  std::printf("Retargeting (synthetic truth from %s's first frame, target face %.0f px wide):\n"
              "  automatic correspondence: median %.2f px, p90 %.2f px (similarity alone %.2f px; aligned by %s)\n",
              clips[0].c_str(), t.face_width_px, t.match_median_px, t.match_p90_px, t.match_similarity_median_px,
              t.eyes ? "the eyes" : "the face boxes");
  std::printf("  on the same face %d frames later (against %zu tracked knots): median %.2f px, p90 %.2f px\n"
              "    (similarity alone %.2f px)\n",
              t.real_gap_frames, t.real_knots, t.real_match_median_px, t.real_match_p90_px, t.real_similarity_median_px);
  for (const auto& r : t.rows)
    std::printf("  %-10s %-26s median %.2f px (%.2f %% of the face), p90 %.2f px\n", r.correspondence.c_str(),
                r.mode.c_str(), r.median_error_px, r.median_error_pct, r.p90_error_px);
  return 0;
}

int BenchNaivePixels(Args& a) {
  int examples = 40;
  std::string err;
  if (!NumberOption(a, "--examples", 4, 2000, &examples, &err)) return Fail(err);
  if (a.options.count("--every") || a.options.count("--frames") || !a.positional.empty())
    return Fail("the naive-pixels suite takes --examples, --out and --json only");
  const std::string dir = a.options.count("--out") ? a.options["--out"] : "knotcast-bench";
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return Fail("cannot make " + dir);
  const std::string picture = dir + "/naive_pixels.png";
  auto rows = kd::RunNaivePixels(examples, picture);
  if (!rows.ok()) return Fail(rows.status());
  if (a.flags.count("--json")) {
    std::vector<kd::JsonObject> j;
    for (const auto& r : *rows) j.push_back(kd::ToJson(r));
    std::printf("%s\n", kd::JsonObject().Add("examples", double(examples)).Add("picture", picture).Add("rows", j).str().c_str());
    return 0;
  }
  std::printf("Naive pixel learning (Appendix 2): a wire-frame cube from %d directions on the sphere, 8 unseen\n"
              "views; pictures in %s\n", examples, picture.c_str());
  std::printf("  %-20s %-7s %8s %11s %8s %7s\n", "network", "learned", "RMSE", "brightness", "ghosts", "SSIM");
  for (const auto& r : *rows)
    std::printf("  %-20s %-7s %8.2f %11.3f %8.3f %7.3f\n", r.network.c_str(), r.learned.c_str(), r.rmse, r.brightness,
                r.ghost_share, r.ssim);
  return 0;
}

int Bench(int argc, char** argv) {
  Args a;
  std::string err;
  if (!Parse(argc, argv, 2,
             With(kEncodeValueOptions,
                  {"--suite", "--out", "--codecs", "--roi", "--frames", "--max-points", "--sizes", "--repeats",
                   "--every", "--examples"}),
             With(kEncodeFlags, {"--json", "--keep"}), &a, &err))
    return Fail(err);
  if (a.flags.count("help")) return std::fputs(kBenchHelp, stdout), 0;
  const std::string suite = a.options.count("--suite") ? a.options["--suite"] : "rd";
  a.options.erase("--suite");
  if (suite == "rd") {
    if (a.options.count("--sizes")) return Fail("--sizes is an option of the scaling suite");
    return BenchRateQuality(a);
  }
  if (suite == "speed") {
    for (const char* o : {"--codecs", "--roi", "--max-points", "--sizes", "--out"})
      if (a.options.count(o)) return Fail(std::string(o) + " is not an option of the speed suite");
    return BenchSpeed(a);
  }
  if (suite == "animation" || suite == "naive-pixels") {
    for (const auto& [o, v] : a.options)
      if (o != "--frames" && o != "--every" && o != "--examples" && o != "--out")
        return Fail(o + " is not an option of the " + suite + " suite");
    return suite == "animation" ? BenchAnimation(a) : BenchNaivePixels(a);
  }
  if (a.options.count("--every") || a.options.count("--examples"))
    return Fail("--every and --examples are options of the animation and naive-pixels suites");
  if (a.options.count("--repeats")) return Fail("--repeats is an option of the speed suite");
  if (suite == "scaling") {
    for (const char* o : {"--codecs", "--roi", "--max-points"})
      if (a.options.count(o)) return Fail(std::string(o) + " is not an option of the scaling suite");
    return BenchScaling(a);
  }
  if (suite == "params") {
    for (const char* o : {"--out", "--codecs", "--frames", "--max-points", "--packet-interval", "--sizes"})
      if (a.options.count(o)) return Fail(std::string(o) + " is not an option of the params suite");
    if (a.flags.count("--keep")) return Fail("--keep is not an option of the params suite");
    return BenchParams(a);
  }
  return Fail("unknown bench suite " + suite + " (rd, scaling, speed, params, animation, naive-pixels)");
}

// SIGINT, SIGTERM: the temporaries go, one line is said, and the exit is
// 128 + the signal, as a shell reports a killed program.
static void OnInterrupt(int sig) {
  kd::RemoveTemporaries();
  static const char kLine[] = "knotcast: interrupted\n";
  if (write(STDERR_FILENO, kLine, sizeof kLine - 1) < 0) {
  }
  _exit(128 + sig);
}

int main(int argc, char** argv) {
  if (argc < 2) return std::fputs("knotcast: missing command (try knotcast --help)\n", stderr), 2;
  // One thread: the codec is built for one core, and its speed figures are one core's.
  cv::setNumThreads(1);
#ifdef M_MMAP_THRESHOLD
  // glibc gives every block of 128 KB or more back to the kernel when it is
  // freed (raising that bound only up to 32 MB), so the picture-sized buffers
  // the codec and libaom allocate anew (a refresh starts several AV1
  // encoders) are faulted in and zeroed again each time. Kept in the heap:
  // half the page faults of an encode and 6-7 % less of its CPU time
  // (Megamind.avi at 720x528: 14.7 against 29-32 thousand faults, 2.12-2.18
  // against 2.28-2.33 s), for 7 MB more resident memory.
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 128 << 20);
#endif
  // A write past a file size limit then fails (EFBIG) and is reported, its
  // temporary removed, instead of the signal killing the program.
  std::signal(SIGXFSZ, SIG_IGN);
  for (const int sig : {SIGINT, SIGTERM}) {
    struct sigaction now {}, before {};
    now.sa_handler = OnInterrupt;
    sigemptyset(&now.sa_mask);
    // A signal ignored from the start (a background job) stays ignored.
    if (sigaction(sig, nullptr, &before) == 0 && before.sa_handler != SIG_IGN) sigaction(sig, &now, nullptr);
  }
  // Errors are reported in one line of our own; FFmpeg's and OpenCV's logs would add more.
  setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_SILENT);
  const std::string cmd = argv[1];
  try {
    if (cmd == "encode") return Encode(argc, argv);
    if (cmd == "decode") return Decode(argc, argv);
    if (cmd == "demo") return Demo(argc, argv);
    if (cmd == "send") return Send(argc, argv);
    if (cmd == "recv") return Recv(argc, argv);
    if (cmd == "keygen") return Keygen(argc, argv);
    if (cmd == "bench") return Bench(argc, argv);
    if (cmd == "animate") return kd::Animate(argc, argv);
    if (cmd == "-h" || cmd == "--help" || cmd == "help") return std::fputs(kUsage, stdout), 0;
  } catch (const std::exception& e) {
    return Fail(std::string("internal error: ") + e.what());
  }
  std::fprintf(stderr, "knotcast: unknown command %s (try knotcast --help)\n", cmd.c_str());
  return 2;
}
