#include "events/warp.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"

namespace evn::events {
namespace {
bool inside(double x, double y, int w, int h, double border = 1e-4) {
  return x >= 0 && y >= 0 && x < w - border && y < h - border;
}
void push(WarpedEvents& o, double x, double y, int64_t t, int8_t p) {
  o.x.push_back(static_cast<float>(x));
  o.y.push_back(static_cast<float>(y));
  o.t.push_back(t);
  o.p.push_back(p);
}
}  // namespace

WarpedEvents warp_events(const EventStream& ev, const std::array<double, 9>& H, int out_w, int out_h, WarpStats* stats) {
  if (out_w <= 0 || out_h <= 0) fail("warp_events", "invalid output geometry ", out_w, "x", out_h);
  for (double v : H)
    if (!std::isfinite(v)) fail("warp_events", "homography has a non-finite entry");
  WarpedEvents o;
  o.width = out_w;
  o.height = out_h;
  WarpStats st;
  for (size_t i = 0; i < ev.size(); ++i) {
    const double x = ev.x[i], y = ev.y[i];
    const double w = H[6] * x + H[7] * y + H[8];
    if (!(std::abs(w) > 1e-12)) {
      ++st.dropped;
      continue;
    }
    const double u = (H[0] * x + H[1] * y + H[2]) / w, v = (H[3] * x + H[4] * y + H[5]) / w;
    if (!inside(u, v, out_w, out_h)) {
      ++st.dropped;
      continue;
    }
    push(o, u, v, ev.t[i], ev.p[i]);
    ++st.kept;
  }
  if (stats) *stats = st;
  return o;
}

WarpedEvents remap_events(const EventStream& ev, const std::vector<float>& map_x, const std::vector<float>& map_y,
                          int out_w, int out_h, WarpStats* stats, double border) {
  if (!(border >= 0) || border >= std::min(out_w, out_h)) fail("remap_events", "border ", border, " outside [0, ", std::min(out_w, out_h), ")");
  const size_t n = static_cast<size_t>(ev.width) * ev.height;
  if (!ev.width || map_x.size() != n || map_y.size() != n)
    fail("remap_events", "maps have ", map_x.size(), " / ", map_y.size(), " entries, the ", ev.width, "x", ev.height,
         " sensor needs ", n);
  WarpedEvents o;
  o.width = out_w;
  o.height = out_h;
  WarpStats st;
  for (size_t i = 0; i < ev.size(); ++i) {
    const size_t k = static_cast<size_t>(ev.y[i]) * ev.width + ev.x[i];
    const double u = map_x[k], v = map_y[k];
    if (!inside(u, v, out_w, out_h, border)) {
      ++st.dropped;
      continue;
    }
    push(o, u, v, ev.t[i], ev.p[i]);
    ++st.kept;
  }
  if (stats) *stats = st;
  return o;
}

EventStream to_pixels(const WarpedEvents& ev) {
  EventStream o;
  o.width = ev.width;
  o.height = ev.height;
  o.reserve(ev.size());
  for (size_t i = 0; i < ev.size(); ++i) {
    if (!(ev.x[i] >= 0 && ev.y[i] >= 0 && ev.x[i] < ev.width && ev.y[i] < ev.height))
      fail("to_pixels", "event ", i, " at (", ev.x[i], ", ", ev.y[i], ") outside the ", ev.width, "x", ev.height, " sensor");
    o.push(static_cast<uint16_t>(ev.x[i]), static_cast<uint16_t>(ev.y[i]), ev.t[i], ev.p[i]);
  }
  return o;
}

}  // namespace evn::events
