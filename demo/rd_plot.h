// Rate-quality plots drawn with OpenCV: panels of curves on a log-rate axis,
// with axes, ticks, labels and a legend, written as one PNG.
#ifndef KNOTCAST_DEMO_RD_PLOT_H_
#define KNOTCAST_DEMO_RD_PLOT_H_

#include <string>
#include <vector>

#include "bd_rate.h"
#include "knotcast/status.h"

namespace knotcast::demo {

struct PlotSeries {
  std::string name;
  std::vector<RdPoint> points;  // x = rate, y = quality
};

struct PlotPanel {
  std::string title, x_label = "bitrate, kbit/s (log scale)", y_label;
  std::vector<PlotSeries> series;  // the first is drawn boldest (knotcast)
  bool has_baseline = false;       // a dashed horizontal line, e.g. the frozen first frame
  double baseline = 0;
  std::string baseline_label;
  bool log_x = true;
  bool legend_top_left = false;  // else bottom right, where rate-quality curves leave room
};

// Panels in a grid of `columns`, each 720x480 pixels; the file appears whole or not at all.
Status WritePlot(const std::string& path, const std::vector<PlotPanel>& panels, int columns);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_RD_PLOT_H_
