#include "events/voxel_grid.h"

#include <algorithm>
#include <cmath>

#include "core/parallel.h"

namespace evn::events {

void VoxelGridOptions::check() const {
  if (bins < 1 || bins > 1024 || tile < 1 || (time == TimeNormalisation::kWindow && t1 <= t0))
    fail("voxel_grid", "invalid options bins=", bins, " tile=", tile, " window [", t0, ", ", t1, ")");
}

WarpedEvents to_float(const EventStream& ev) {
  WarpedEvents w;
  w.width = ev.width;
  w.height = ev.height;
  w.x.assign(ev.x.begin(), ev.x.end());
  w.y.assign(ev.y.begin(), ev.y.end());
  w.t = ev.t;
  w.p = ev.p;
  return w;
}

namespace {

struct TimeMap {
  double origin = 0, scale = 0;  // t_norm = (t - origin) * scale
};

TimeMap time_map(const std::vector<int64_t>& t, const VoxelGridOptions& o) {
  TimeMap m;
  if (o.time == TimeNormalisation::kWindow) {
    m.origin = static_cast<double>(o.t0);
    m.scale = (o.bins - 1) / static_cast<double>(o.t1 - o.t0);
  } else if (!t.empty()) {
    m.origin = static_cast<double>(t.front());
    const double span = static_cast<double>(t.back() - t.front());
    m.scale = span > 0 ? (o.bins - 1) / span : 0.0;  // 0 or 1 event, equal timestamps: all in bin 0
  }
  return m;
}

constexpr int kBandRows = 16;

// Coordinates as float or uint16: the integer path skips the spatial weights.
template <class C>
Tensor build(const C& xs, const C& ys, const std::vector<int64_t>& ts, const std::vector<int8_t>& ps, int W, int H,
             const VoxelGridOptions& o, VoxelGridStats* stats) {
  using V = typename C::value_type;
  constexpr bool kFloat = std::is_floating_point_v<V>;
  o.check();
  if (W <= 0 || H <= 0) fail("voxel_grid", "unknown sensor geometry ", W, "x", H);
  const size_t n = ts.size();
  const int B = o.bins, C_out = B + (o.mask_channel ? 1 : 0);
  const int64_t HW = static_cast<int64_t>(H) * W;
  for (size_t i = 0; i < n; ++i) {
    const double x = xs[i], y = ys[i];
    if (!(x >= 0 && y >= 0 && x < W && y < H))  // also catches NaN
      fail("voxel_grid", "event ", i, " at (", x, ", ", y, ") outside the ", W, "x", H, " sensor");
  }
  const TimeMap tm = time_map(ts, o);
  // Bucket event indices by row band (stable: increasing index), bilinear events into both bands.
  const int nb = (H + kBandRows - 1) / kBandRows;
  std::vector<int64_t> start(static_cast<size_t>(nb) + 1, 0);
  auto band_of = [&](int row) { return row / kBandRows; };
  for (size_t i = 0; i < n; ++i) {
    const int y0 = static_cast<int>(ys[i]);
    ++start[static_cast<size_t>(band_of(y0)) + 1];
    if (kFloat && y0 + 1 < H && band_of(y0 + 1) != band_of(y0)) ++start[static_cast<size_t>(band_of(y0 + 1)) + 1];
  }
  for (int b = 0; b < nb; ++b) start[static_cast<size_t>(b) + 1] += start[static_cast<size_t>(b)];
  std::vector<uint32_t> order(static_cast<size_t>(start.back()));
  {
    std::vector<int64_t> fillp(start.begin(), start.end() - 1);
    for (size_t i = 0; i < n; ++i) {
      const int y0 = static_cast<int>(ys[i]);
      order[static_cast<size_t>(fillp[static_cast<size_t>(band_of(y0))]++)] = static_cast<uint32_t>(i);
      if (kFloat && y0 + 1 < H && band_of(y0 + 1) != band_of(y0))
        order[static_cast<size_t>(fillp[static_cast<size_t>(band_of(y0 + 1))]++)] = static_cast<uint32_t>(i);
    }
  }
  Tensor out({C_out, H, W});
  float* g = out.data();
  std::vector<uint8_t> hit(static_cast<size_t>(HW), 0);
  std::vector<double> bsum(static_cast<size_t>(nb)), bsq(static_cast<size_t>(nb));
  std::vector<int64_t> bcnt(static_cast<size_t>(nb));
  parallel_for(0, nb, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) {
      const int r0 = static_cast<int>(b) * kBandRows, r1 = std::min(H, r0 + kBandRows);
      for (int64_t k = start[static_cast<size_t>(b)]; k < start[static_cast<size_t>(b) + 1]; ++k) {
        const size_t i = order[static_cast<size_t>(k)];
        const double tn = (static_cast<double>(ts[i]) - tm.origin) * tm.scale;
        const int tb = static_cast<int>(tn);  // truncation, as EI-Nexus
        const float ft = static_cast<float>(tn - tb), pv = static_cast<float>(ps[i]);
        if constexpr (kFloat) {
          const int x0 = static_cast<int>(xs[i]), y0 = static_cast<int>(ys[i]);
          const float fx = static_cast<float>(xs[i] - x0), fy = static_cast<float>(ys[i] - y0);
          for (int dy = 0; dy < 2; ++dy) {
            const int yy = y0 + dy;
            if (yy < r0 || yy >= r1) continue;
            for (int dx = 0; dx < 2; ++dx) {
              const int xx = x0 + dx;
              if (xx >= W) continue;
              const float ws = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
              if (ws == 0) continue;
              const int64_t pix = static_cast<int64_t>(yy) * W + xx;
              if (tb >= 0 && tb < B) g[tb * HW + pix] += pv * ws * (1 - ft);
              if (tb + 1 >= 0 && tb + 1 < B) g[(tb + 1) * HW + pix] += pv * ws * ft;
            }
          }
          if (y0 >= r0 && y0 < r1) hit[static_cast<size_t>(static_cast<int64_t>(y0) * W + x0)] = 1;
        } else {
          const int64_t pix = static_cast<int64_t>(ys[i]) * W + xs[i];
          if (tb >= 0 && tb < B) g[tb * HW + pix] += pv * (1 - ft);
          if (tb + 1 < B) g[(tb + 1) * HW + pix] += pv * ft;
          hit[static_cast<size_t>(pix)] = 1;
        }
      }
      // Statistics of the non-zero voxels of this band, in a fixed order.
      double s = 0, q = 0;
      int64_t c = 0;
      for (int bin = 0; bin < B; ++bin) {
        const float* row = g + bin * HW + static_cast<int64_t>(r0) * W;
        for (int64_t k = 0; k < static_cast<int64_t>(r1 - r0) * W; ++k)
          if (row[k] != 0) {
            s += row[k];
            q += static_cast<double>(row[k]) * row[k];
            ++c;
          }
      }
      bsum[static_cast<size_t>(b)] = s;
      bsq[static_cast<size_t>(b)] = q;
      bcnt[static_cast<size_t>(b)] = c;
    }
  });
  double s = 0, q = 0;
  int64_t c = 0;
  for (int b = 0; b < nb; ++b) {
    s += bsum[static_cast<size_t>(b)];
    q += bsq[static_cast<size_t>(b)];
    c += bcnt[static_cast<size_t>(b)];
  }
  const double mean = c ? s / c : 0.0;
  const double var = c > 1 ? std::max(0.0, (q - c * mean * mean) / (c - 1)) : 0.0;
  const double sd = std::sqrt(var);
  if (o.normalise && c > 0) {
    const float m = static_cast<float>(mean), inv = sd > 0 ? static_cast<float>(1.0 / sd) : 1.f;
    parallel_for(0, static_cast<int64_t>(B) * HW, 1 << 16, [&](int64_t a, int64_t e) {
      for (int64_t k = a; k < e; ++k)
        if (g[k] != 0) g[k] = (g[k] - m) * inv;
    });
  }
  int64_t active = 0;
  for (uint8_t h : hit) active += h;
  if (o.mask_channel) {
    float* mk = g + static_cast<int64_t>(B) * HW;
    for (int64_t k = 0; k < HW; ++k) mk[k] = hit[static_cast<size_t>(k)] ? 1.f : 0.f;
  }
  if (stats) {
    VoxelGridStats& st = *stats;
    st = VoxelGridStats();
    st.events = static_cast<int64_t>(n);
    st.active_pixels = active;
    st.mean = mean;
    st.stddev = sd;
    st.tiles_x = (W + o.tile - 1) / o.tile;
    st.tiles_y = (H + o.tile - 1) / o.tile;
    std::vector<uint8_t> tl(static_cast<size_t>(st.tiles_x) * st.tiles_y, 0);
    for (int yy = 0; yy < H; ++yy)
      for (int xx = 0; xx < W; ++xx)
        if (hit[static_cast<size_t>(yy) * W + xx]) tl[static_cast<size_t>(yy / o.tile) * st.tiles_x + xx / o.tile] = 1;
    for (size_t k = 0; k < tl.size(); ++k)
      if (tl[k]) st.active_tiles.push_back(static_cast<int32_t>(k));
    st.active_pixel_fraction = static_cast<double>(active) / static_cast<double>(HW);
    st.active_tile_fraction = static_cast<double>(st.active_tiles.size()) / static_cast<double>(tl.size());
  }
  return out;
}

}  // namespace

Tensor voxel_grid(const EventStream& ev, const VoxelGridOptions& o, VoxelGridStats* stats) {
  return build(ev.x, ev.y, ev.t, ev.p, ev.width, ev.height, o, stats);
}

Tensor voxel_grid(const WarpedEvents& ev, const VoxelGridOptions& o, VoxelGridStats* stats) {
  return build(ev.x, ev.y, ev.t, ev.p, ev.width, ev.height, o, stats);
}

Tensor voxel_grid_reference(const WarpedEvents& ev, const VoxelGridOptions& o) {
  const int W = ev.width, H = ev.height, B = o.bins;
  std::vector<double> v(static_cast<size_t>(B) * H * W, 0.0);
  std::vector<uint8_t> hit(static_cast<size_t>(H) * W, 0);
  const TimeMap tm = time_map(ev.t, o);
  for (size_t i = 0; i < ev.size(); ++i) {
    const double tn = (static_cast<double>(ev.t[i]) - tm.origin) * tm.scale;
    const int x0 = static_cast<int>(ev.x[i]), y0 = static_cast<int>(ev.y[i]), t0 = static_cast<int>(tn);
    hit[static_cast<size_t>(y0) * W + x0] = 1;
    for (int dx = 0; dx < 2; ++dx)
      for (int dy = 0; dy < 2; ++dy)
        for (int dt = 0; dt < 2; ++dt) {
          const int xx = x0 + dx, yy = y0 + dy, tt = t0 + dt;
          if (xx >= W || yy >= H || tt < 0 || tt >= B) continue;
          const double w = ev.p[i] * (1 - std::abs(xx - ev.x[i])) * (1 - std::abs(yy - ev.y[i])) * (1 - std::abs(tt - tn));
          v[(static_cast<size_t>(tt) * H + yy) * W + xx] += w;
        }
  }
  double s = 0, q = 0;
  int64_t c = 0;
  for (double x : v)
    if (x != 0) {
      s += x;
      q += x * x;
      ++c;
    }
  const double mean = c ? s / c : 0, sd = c > 1 ? std::sqrt(std::max(0.0, (q - c * mean * mean) / (c - 1))) : 0;
  Tensor out({B + (o.mask_channel ? 1 : 0), H, W});
  for (size_t k = 0; k < v.size(); ++k)
    out[static_cast<int64_t>(k)] = static_cast<float>(o.normalise && v[k] != 0 ? (v[k] - mean) / (sd > 0 ? sd : 1) : v[k]);
  if (o.mask_channel)
    for (size_t k = 0; k < hit.size(); ++k) out[static_cast<int64_t>(B) * H * W + static_cast<int64_t>(k)] = hit[k];
  return out;
}

}  // namespace evn::events
