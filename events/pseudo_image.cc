#include "events/pseudo_image.h"

#include <cmath>

#include "core/error.h"

namespace evn::events {
namespace {
void need_geometry(const char* op, const EventStream& ev) {
  if (ev.width <= 0 || ev.height <= 0) fail(op, "unknown sensor geometry ", ev.width, "x", ev.height);
  for (size_t i = 0; i < ev.size(); ++i)
    if (ev.x[i] >= ev.width || ev.y[i] >= ev.height)
      fail(op, "event ", i, " at (", ev.x[i], ", ", ev.y[i], ") outside the ", ev.width, "x", ev.height, " sensor");
}
}  // namespace

std::vector<uint8_t> latest_polarity_bgr(const EventStream& ev) {
  need_geometry("latest_polarity_bgr", ev);
  std::vector<uint8_t> img(static_cast<size_t>(ev.width) * ev.height * 3, 0);
  for (size_t i = 0; i < ev.size(); ++i) {
    uint8_t* px = img.data() + (static_cast<size_t>(ev.y[i]) * ev.width + ev.x[i]) * 3;
    if (ev.p[i] > 0) {
      px[0] = 0;
      px[2] = 128;
    } else {
      px[0] = 255;
      px[2] = 0;
    }
  }
  return img;
}

Tensor count_image(const EventStream& ev) {
  need_geometry("count_image", ev);
  Tensor c({2, ev.height, ev.width});
  const int64_t HW = static_cast<int64_t>(ev.height) * ev.width;
  for (size_t i = 0; i < ev.size(); ++i) c[(ev.p[i] > 0 ? HW : 0) + static_cast<int64_t>(ev.y[i]) * ev.width + ev.x[i]] += 1;
  return c;
}

Tensor time_surface(const EventStream& ev, double tau_us) {
  need_geometry("time_surface", ev);
  if (!(tau_us > 0)) fail("time_surface", "tau must be positive, got ", tau_us);
  Tensor s({2, ev.height, ev.width});
  if (ev.empty()) return s;
  const int64_t HW = static_cast<int64_t>(ev.height) * ev.width;
  std::vector<int64_t> last(static_cast<size_t>(2 * HW), INT64_MIN);
  for (size_t i = 0; i < ev.size(); ++i)
    last[static_cast<size_t>((ev.p[i] > 0 ? HW : 0) + static_cast<int64_t>(ev.y[i]) * ev.width + ev.x[i])] = ev.t[i];
  const int64_t tr = ev.t.back();
  for (int64_t k = 0; k < 2 * HW; ++k)
    if (last[static_cast<size_t>(k)] != INT64_MIN)
      s[k] = static_cast<float>(std::exp(-static_cast<double>(tr - last[static_cast<size_t>(k)]) / tau_us));
  return s;
}

}  // namespace evn::events
