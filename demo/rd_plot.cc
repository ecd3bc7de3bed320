#include "rd_plot.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "video_io.h"

namespace knotcast::demo {
namespace {

constexpr int kPanelW = 720, kPanelH = 480;
constexpr int kLeft = 78, kRight = 18, kTop = 40, kBottom = 58;

const cv::Scalar kInk(40, 40, 40), kGrid(225, 225, 225), kWhite(255, 255, 255);
// Distinguishable colours (BGR), knotcast first.
const cv::Scalar kColours[] = {{40, 40, 220}, {200, 110, 30}, {60, 160, 60}, {170, 60, 170}, {30, 150, 220},
                               {120, 120, 120}, {150, 150, 30}};

std::string Number(double v) {
  char b[32];
  const double a = std::abs(v);
  if (a >= 100 || a == std::floor(a)) std::snprintf(b, sizeof b, "%.0f", v);
  else if (a >= 10) std::snprintf(b, sizeof b, "%.1f", v);
  else if (a >= 1) std::snprintf(b, sizeof b, "%.2g", v);
  else std::snprintf(b, sizeof b, "%.3g", v);
  return b;
}

// About `want` round steps over [lo, hi].
double NiceStep(double lo, double hi, int want) {
  const double raw = (hi - lo) / std::max(1, want);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 2.5, 5.0, 10.0})
    if (raw <= m * p) return m * p;
  return 10 * p;
}

void Text(cv::Mat& img, const std::string& s, cv::Point at, double scale, const cv::Scalar& c, int thick = 1) {
  cv::putText(img, s, at, cv::FONT_HERSHEY_SIMPLEX, scale, c, thick, cv::LINE_AA);
}

int TextWidth(const std::string& s, double scale) {
  int base = 0;
  return cv::getTextSize(s, cv::FONT_HERSHEY_SIMPLEX, scale, 1, &base).width;
}

void DrawPanel(cv::Mat& img, const PlotPanel& p) {
  img.setTo(kWhite);
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  auto fx = [&](double r) { return p.log_x ? std::log10(r) : r; };
  for (const PlotSeries& s : p.series)
    for (const RdPoint& q : s.points)
      if (q.rate > 0 && std::isfinite(q.quality))
        x0 = std::min(x0, fx(q.rate)), x1 = std::max(x1, fx(q.rate)), y0 = std::min(y0, q.quality),
        y1 = std::max(y1, q.quality);
  if (p.has_baseline) y0 = std::min(y0, p.baseline), y1 = std::max(y1, p.baseline);
  Text(img, p.title, {kLeft, 26}, 0.6, kInk, 1);
  if (!(x1 >= x0) || !(y1 >= y0)) {
    Text(img, "no points", {kPanelW / 2 - 40, kPanelH / 2}, 0.6, kInk);
    return;
  }
  if (x1 - x0 < 0.1) x0 -= 0.05, x1 += 0.05;
  const double ypad = std::max((y1 - y0) * 0.06, 1e-3);
  y0 -= ypad, y1 += ypad;
  const double xpad = (x1 - x0) * 0.04;
  x0 -= xpad, x1 += xpad;
  const int W = kPanelW - kLeft - kRight, H = kPanelH - kTop - kBottom;
  auto px = [&](double x) { return kLeft + int(std::lround((x - x0) / (x1 - x0) * W)); };
  auto py = [&](double y) { return kTop + H - int(std::lround((y - y0) / (y1 - y0) * H)); };
  // Grid and ticks: log axis at 1, 2, 5 x 10^k; linear y at round steps.
  // Within a decade or so every whole multiple is labelled, else 1, 2 and 5.
  const std::vector<double> mantissas =
      x1 - x0 < 1.2 ? std::vector<double>{1, 2, 3, 4, 5, 6, 7, 8, 9} : std::vector<double>{1, 2, 5};
  for (int e = int(std::floor(x0)) - 1; e <= int(std::ceil(x1)) + 1 && p.log_x; ++e)
    for (double m : mantissas) {
      const double v = std::log10(m) + e;
      if (v < x0 || v > x1) continue;
      cv::line(img, {px(v), kTop}, {px(v), kTop + H}, kGrid, 1);
      const std::string label = Number(m * std::pow(10.0, e));
      Text(img, label, {px(v) - TextWidth(label, 0.45) / 2, kTop + H + 20}, 0.45, kInk);
    }
  if (!p.log_x) {
    const double step = NiceStep(x0, x1, 8);
    for (double v = std::ceil(x0 / step) * step; v <= x1; v += step) {
      cv::line(img, {px(v), kTop}, {px(v), kTop + H}, kGrid, 1);
      Text(img, Number(v), {px(v) - TextWidth(Number(v), 0.45) / 2, kTop + H + 20}, 0.45, kInk);
    }
  }
  const double ystep = NiceStep(y0, y1, 7);
  for (double v = std::ceil(y0 / ystep) * ystep; v <= y1 + 1e-12; v += ystep) {
    cv::line(img, {kLeft, py(v)}, {kLeft + W, py(v)}, kGrid, 1);
    const std::string label = Number(std::abs(v) < ystep * 1e-6 ? 0.0 : v);
    Text(img, label, {kLeft - 8 - TextWidth(label, 0.45), py(v) + 5}, 0.45, kInk);
  }
  cv::rectangle(img, {kLeft, kTop}, {kLeft + W, kTop + H}, kInk, 1);
  Text(img, p.x_label, {kLeft + W / 2 - TextWidth(p.x_label, 0.5) / 2, kPanelH - 14}, 0.5, kInk);
  {  // the y label, turned
    cv::Mat label(30, TextWidth(p.y_label, 0.5) + 10, CV_8UC3, kWhite);
    Text(label, p.y_label, {5, 20}, 0.5, kInk);
    cv::Mat turned;
    cv::rotate(label, turned, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int y = std::max(0, kTop + H / 2 - turned.rows / 2);
    if (y + turned.rows <= img.rows && turned.cols <= kLeft) turned.copyTo(img(cv::Rect(4, y, turned.cols, turned.rows)));
  }
  if (p.has_baseline) {
    for (int x = kLeft; x < kLeft + W; x += 12) cv::line(img, {x, py(p.baseline)}, {std::min(x + 6, kLeft + W), py(p.baseline)}, {90, 90, 90}, 1);
  }
  // Curves, then the legend on white.
  for (size_t i = 0; i < p.series.size(); ++i) {
    const PlotSeries& s = p.series[i];
    const cv::Scalar c = kColours[i % std::size(kColours)];
    const int thick = i == 0 ? 3 : 2;
    std::vector<RdPoint> pts = s.points;
    std::sort(pts.begin(), pts.end(), [](const RdPoint& a, const RdPoint& b) { return a.rate < b.rate; });
    for (size_t k = 0; k + 1 < pts.size(); ++k)
      cv::line(img, {px(fx(pts[k].rate)), py(pts[k].quality)}, {px(fx(pts[k + 1].rate)), py(pts[k + 1].quality)}, c,
               thick, cv::LINE_AA);
    for (const RdPoint& q : pts) cv::circle(img, {px(fx(q.rate)), py(q.quality)}, i == 0 ? 5 : 4, c, -1, cv::LINE_AA);
  }
  const int entries = int(p.series.size()) + (p.has_baseline ? 1 : 0);
  int widest = 0;
  for (const PlotSeries& s : p.series) widest = std::max(widest, TextWidth(s.name, 0.5));
  if (p.has_baseline) widest = std::max(widest, TextWidth(p.baseline_label, 0.5));
  const int box_w = widest + 60, box_h = entries * 22 + 8;
  const cv::Rect box = p.legend_top_left ? cv::Rect(kLeft + 8, kTop + 8, box_w, box_h)
                                          : cv::Rect(kLeft + W - box_w - 8, kTop + H - box_h - 8, box_w, box_h);
  cv::rectangle(img, box, kWhite, -1);
  cv::rectangle(img, box, {190, 190, 190}, 1);
  int legend_y = box.y + 20;
  const int lx = box.x + 8;
  for (size_t i = 0; i < p.series.size(); ++i) {
    const cv::Scalar c = kColours[i % std::size(kColours)];
    cv::line(img, {lx, legend_y - 5}, {lx + 28, legend_y - 5}, c, i == 0 ? 3 : 2, cv::LINE_AA);
    cv::circle(img, {lx + 14, legend_y - 5}, 4, c, -1, cv::LINE_AA);
    Text(img, p.series[i].name, {lx + 36, legend_y}, 0.5, kInk);
    legend_y += 22;
  }
  if (p.has_baseline) {
    for (int x = lx; x < lx + 28; x += 12) cv::line(img, {x, legend_y - 5}, {x + 6, legend_y - 5}, {90, 90, 90}, 1);
    Text(img, p.baseline_label, {lx + 36, legend_y}, 0.5, kInk);
  }
}

}  // namespace

Status WritePlot(const std::string& path, const std::vector<PlotPanel>& panels, int columns) {
  if (panels.empty() || columns < 1) return InvalidArgument("plot: nothing to draw");
  const int cols = std::min<int>(columns, int(panels.size()));
  const int rows = (int(panels.size()) + cols - 1) / cols;
  cv::Mat sheet(rows * kPanelH, cols * kPanelW, CV_8UC3, kWhite);
  for (size_t i = 0; i < panels.size(); ++i) {
    cv::Mat cell = sheet(cv::Rect(int(i % cols) * kPanelW, int(i / cols) * kPanelH, kPanelW, kPanelH));
    DrawPanel(cell, panels[i]);
  }
  return WritePicture(path, sheet);
}

}  // namespace knotcast::demo
