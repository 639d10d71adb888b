#pragma once
// Line charts as PNG (OpenCV drawing, atomic write): loss curves, training logs. One series per
// name, drawn in name order with a legend; x and y ranges from the data.
#include <map>
#include <string>
#include <utility>
#include <vector>

namespace evn::tools {

struct LinePlot {
  std::string title, xlabel, ylabel;
  std::map<std::string, std::vector<std::pair<double, double>>> series;  // name -> (x, y) points
  int smooth = 1;  // centred moving average over this many points (1: raw)
};

void write_line_plot(const std::string& path, const LinePlot& p);

}  // namespace evn::tools
