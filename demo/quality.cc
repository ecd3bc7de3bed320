#include "quality.h"

#include <algorithm>
#include <array>
#include <cstdio>
#include <cstdlib>
#include <regex>

namespace knotcast::demo {

std::string ShellQuote(const std::string& s) {
  std::string o = "'";
  for (char c : s) o += (c == '\'') ? std::string("'\\''") : std::string(1, c);
  return o + "'";
}

Region FaceRegion(int x, int y, int w, int h, int width, int height) {
  if (w <= 0 || h <= 0) return {};
  Region r{x, y, w & ~1, h & ~1};
  r.width = std::min(r.width, (width - r.x) & ~1);
  r.height = std::min(r.height, (height - r.y) & ~1);
  return r.width > 0 && r.height > 0 ? r : Region{};
}

bool ParseRegion(const std::string& text, Region* r) {
  // Digits and three commas only: sscanf's %d also takes signs, blanks and
  // numbers past int's range.
  int commas = 0;
  size_t run = 0;
  for (char c : text) {
    if (c == ',') ++commas, run = 0;
    else if (c < '0' || c > '9' || ++run > 5) return false;
  }
  if (commas != 3) return false;
  int x, y, w, h;
  char tail;
  if (std::sscanf(text.c_str(), "%d,%d,%d,%d%c", &x, &y, &w, &h, &tail) != 4) return false;
  if (x < 0 || y < 0 || w < 8 || h < 8 || w > 16384 || h > 16384) return false;
  *r = Region{x, y, w & ~1, h & ~1};
  return true;
}

Result<Quality> MeasureQuality(const std::string& reference, const std::string& distorted, const Region& region) {
  // Frames are paired by index, not timestamp: sources with irregular
  // timestamps (Megamind.avi) would otherwise be compared with the wrong
  // frames, and raw streams without timing (AV1 OBUs) are read at 25 fps.
  // Both inputs get the same clock, frame N at N/25 s exactly (in a time
  // base of 1/25 s: a finer one would round some frames onto others).
  std::string prep = "settb=1/25,setpts=N,format=yuv420p";
  if (!region.whole())
    prep = "crop=" + std::to_string(region.width) + ":" + std::to_string(region.height) + ":" +
           std::to_string(region.x) + ":" + std::to_string(region.y) + "," + prep;
  const std::string graph = "[0:v]" + prep + ",split[a0][a1];[1:v]" + prep + ",split[b0][b1];[b0][a0]ssim;[b1][a1]psnr";
  const std::string cmd = "ffmpeg -nostdin -hide_banner -nostats -i " + ShellQuote(distorted) + " -i " +
                          ShellQuote(reference) + " -lavfi " + ShellQuote(graph) + " -f null - 2>&1";
  std::FILE* p = popen(cmd.c_str(), "r");
  if (!p) return IoError("cannot run ffmpeg");
  std::string out;
  std::array<char, 4096> buf;
  while (std::fgets(buf.data(), buf.size(), p)) out += buf.data();
  const int rc = pclose(p);
  std::smatch m;
  Quality q;
  bool got_ssim = false, got_psnr = false;
  if (std::regex_search(out, m, std::regex(R"(SSIM Y:.*All:([0-9.]+))"))) q.ssim = std::stod(m[1]), got_ssim = true;
  if (std::regex_search(out, m, std::regex(R"(PSNR y:.*average:([0-9.]+|inf))")))
    q.psnr = m[1] == "inf" ? 100.0 : std::stod(m[1]), got_psnr = true;
  if (rc != 0 || !got_ssim || !got_psnr) {
    if (out.find("not found") != std::string::npos && out.find("ffmpeg") != std::string::npos)
      return IoError("ffmpeg is not installed (apt-get install ffmpeg)");
    return IoError("ffmpeg could not compare " + distorted + " with " + reference);
  }
  return q;
}

}  // namespace knotcast::demo
