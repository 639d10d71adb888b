#include "tools/plot.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "core/file_io.h"
#include "geometry/image_mat.h"

namespace evn::tools {

namespace {
std::string num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}
}  // namespace

void write_line_plot(const std::string& path, const LinePlot& p) {
  const int W = 800, H = 480, L = 70, B = 55, T = 50, R = 150;
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  for (const auto& [name, pts] : p.series)
    for (const auto& [x, y] : pts)
      if (std::isfinite(x) && std::isfinite(y)) {
        x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
      }
  if (x0 > x1) fail("plot", path, ": no finite points to draw");
  if (x1 == x0) x1 = x0 + 1;
  if (y1 == y0) y1 = y0 + 1;
  const double pad = 0.05 * (y1 - y0);
  y0 -= pad, y1 += pad;
  cv::Mat c(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  auto px = [&](double x, double y) {
    return cv::Point(L + static_cast<int>((x - x0) / (x1 - x0) * (W - L - R)),
                     H - B - static_cast<int>((y - y0) / (y1 - y0) * (H - B - T)));
  };
  const cv::Scalar black(0, 0, 0), grid(225, 225, 225);
  for (int i = 0; i <= 5; ++i) {
    const double x = x0 + (x1 - x0) * i / 5, y = y0 + (y1 - y0) * i / 5;
    cv::line(c, px(x, y0), px(x, y1), grid, 1);
    cv::line(c, px(x0, y), px(x1, y), grid, 1);
    cv::putText(c, num(x), px(x, y0) + cv::Point(-12, 18), cv::FONT_HERSHEY_SIMPLEX, 0.4, black);
    cv::putText(c, num(y), px(x0, y) + cv::Point(-62, 4), cv::FONT_HERSHEY_SIMPLEX, 0.4, black);
  }
  cv::rectangle(c, px(x0, y0), px(x1, y1), black, 1);
  cv::putText(c, p.title, cv::Point(10, 20), cv::FONT_HERSHEY_SIMPLEX, 0.5, black, 1, cv::LINE_AA);
  cv::putText(c, p.xlabel, cv::Point(L + (W - L - R) / 2 - 30, H - 14), cv::FONT_HERSHEY_SIMPLEX, 0.5, black);
  cv::putText(c, p.ylabel, cv::Point(10, T - 10), cv::FONT_HERSHEY_SIMPLEX, 0.45, black);
  const cv::Scalar colours[] = {{200, 80, 0}, {0, 0, 200}, {0, 140, 0}, {160, 0, 160}, {0, 140, 160}, {90, 90, 90}};
  int k = 0;
  for (const auto& [name, pts] : p.series) {
    const cv::Scalar col = colours[k % 6];
    std::vector<cv::Point> line;
    const int h = std::max(1, p.smooth) / 2;
    for (size_t i = 0; i < pts.size(); ++i) {
      const size_t a = i >= static_cast<size_t>(h) ? i - h : 0, e = std::min(pts.size(), i + h + 1);
      double s = 0;
      int n = 0;
      for (size_t j = a; j < e; ++j)
        if (std::isfinite(pts[j].second)) s += pts[j].second, ++n;
      if (n && std::isfinite(pts[i].first)) line.push_back(px(pts[i].first, s / n));
    }
    cv::polylines(c, line, false, col, 1, cv::LINE_AA);
    cv::putText(c, name, cv::Point(W - R + 12, T + 20 * (k + 1)), cv::FONT_HERSHEY_SIMPLEX, 0.5, col, 1, cv::LINE_AA);
    ++k;
  }
  geometry::write_png(path, c);
}

}  // namespace evn::tools
