// SSIM and PSNR measured the way the field does: FFmpeg's ssim and psnr
// filters on yuv420p, against the source, over every frame.
#ifndef KNOTCAST_DEMO_QUALITY_H_
#define KNOTCAST_DEMO_QUALITY_H_

#include <string>

#include "knotcast/status.h"

namespace knotcast::demo {

struct Region {
  int x = 0, y = 0, width = 0, height = 0;  // width 0: the whole frame
  bool whole() const { return width <= 0 || height <= 0; }
};

struct Quality {
  double ssim = 0;  // FFmpeg's "All"
  double psnr = 0;  // FFmpeg's "average", dB
};

Result<Quality> MeasureQuality(const std::string& reference, const std::string& distorted, const Region& region = {});

// `s` quoted for /bin/sh.
std::string ShellQuote(const std::string& s);

// Parses "x,y,w,h".
bool ParseRegion(const std::string& text, Region* region);

// A face box (x, y, w, h) as a region of a width x height picture: even
// sizes (FFmpeg's crop of 4:2:0), inside the picture; whole when empty.
Region FaceRegion(int x, int y, int w, int h, int width, int height);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_QUALITY_H_
