#include "events/voxel_grid.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>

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

struct Scratch {
  std::vector<uint8_t> hit, touched;
  std::vector<int64_t> active, hit_list;
};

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

// Coordinates as float or uint16: the integer path skips the spatial weights.
// Work is split by time bin: events are time-sorted, so the events splatting into bin b (those
// with trunc(t_norm) in {b - 1, b}) are one contiguous index range, found by binary search. Each
// bin plane is written by one task in event order (deterministic, no bucketing), and the
// statistics and normalisation visit only the touched pixels: O(N + touched * bins) beyond the
// zero fill of the output.
// Coordinates as float or uint16: the integer path skips the spatial weights.
// Work is split by time bin: events are time-sorted, so the events splatting into bin b (those
// with trunc(t_norm) in {b - 1, b}) are one contiguous index range, found by binary search. Each
// bin plane is written by one task in event order (deterministic, no bucketing), and the
// statistics and normalisation visit only the touched pixels: O(N + touched * bins) beyond the
// zero fill of the output. The stages, in order: validate (float), bin ranges, splat (with the
// dense planes' statistics), the mask of events past the last bin, the touched pixels, the sparse
// planes' statistics, normalisation, the mask channel and the stats.
template <class C>
struct GridBuild {
  using V = typename C::value_type;
  static constexpr bool kFloat = std::is_floating_point_v<V>;
  const C& xs;
  const C& ys;
  const std::vector<int64_t>& ts;
  const std::vector<int8_t>& ps;
  const int W, H;
  const VoxelGridOptions& o;
  const int64_t n;
  const int B;
  const int64_t HW;
  TimeMap tm;
  std::vector<int64_t> first;  // first[b] = first event with bin >= b (non-decreasing in the index)
  float* g = nullptr;          // the output planes
  Scratch& scratch;
  bool dense = false;          // many events per pixel: statistics swept per plane right after its splat
  std::vector<double> bsum, bsq;
  std::vector<int64_t> bcnt;

  GridBuild(const C& x, const C& y, const std::vector<int64_t>& t, const std::vector<int8_t>& p, int w, int h,
            const VoxelGridOptions& opt, Scratch& s)
      : xs(x), ys(y), ts(t), ps(p), W(w), H(h), o(opt), n(static_cast<int64_t>(t.size())), B(opt.bins),
        HW(static_cast<int64_t>(h) * w), scratch(s), bsum(static_cast<size_t>(opt.bins)), bsq(static_cast<size_t>(opt.bins)),
        bcnt(static_cast<size_t>(opt.bins)) {}

  // One parallel pass checks bounds and time order and reports the first bad event (lowest index).
  // Integer coordinates fold these checks into the splat (saving a pass over the events) and call
  // this only to name the culprit.
  void validate() const {
    std::atomic<int64_t> bad{n};
    parallel_for(0, n, 1 << 18, [&](int64_t a, int64_t e) {
      bool ok = true;
      for (int64_t i = a; i < e; ++i) {
        const double x = xs[static_cast<size_t>(i)], y = ys[static_cast<size_t>(i)];
        ok &= x >= 0 && y >= 0 && x < W && y < H;  // also false for NaN
        ok &= i == 0 || ts[static_cast<size_t>(i)] >= ts[static_cast<size_t>(i) - 1];
      }
      if (ok) return;
      for (int64_t i = a; i < e; ++i) {
        const double x = xs[static_cast<size_t>(i)], y = ys[static_cast<size_t>(i)];
        if (!(x >= 0 && y >= 0 && x < W && y < H) || (i > 0 && ts[static_cast<size_t>(i)] < ts[static_cast<size_t>(i) - 1])) {
          int64_t cur = bad.load();
          while (i < cur && !bad.compare_exchange_weak(cur, i)) {}
          return;
        }
      }
    });
    if (const int64_t i = bad.load(); i < n) {
      const size_t k = static_cast<size_t>(i);
      const double x = xs[k], y = ys[k];
      if (!(x >= 0 && y >= 0 && x < W && y < H))
        fail("voxel_grid", "event ", i, " at (", x, ", ", y, ") outside the ", W, "x", H, " sensor");
      fail("voxel_grid", "time goes backwards at event ", i, ": ", ts[k], " after ", ts[k - 1]);
    }
  }

  void bin_ranges() {
    tm = time_map(ts, o);
    auto bin_of = [&](int64_t i) {
      const double tn = (static_cast<double>(ts[static_cast<size_t>(i)]) - tm.origin) * tm.scale;
      return static_cast<int>(tn);  // truncation, as EI-Nexus
    };
    first.assign(static_cast<size_t>(B) + 2, 0);
    for (int b = 0; b <= B + 1; ++b) {
      int64_t lo = 0, hi = n;
      while (lo < hi) {
        const int64_t mid = (lo + hi) / 2;
        if (bin_of(mid) < b) lo = mid + 1;
        else hi = mid;
      }
      first[static_cast<size_t>(b)] = lo;
    }
  }

  void plane_stats(int64_t b) {
    const float* __restrict plane = g + b * HW;
    double s = 0, q = 0;
    int64_t c = 0;
    const int64_t len = HW;
    // Blocks of float partial sums (vectorisable), added into doubles in a fixed order.
    for (int64_t k0 = 0; k0 < len; k0 += 4096) {
      const int64_t k1 = std::min(len, k0 + 4096);
      float fs = 0, fq = 0;
      int64_t fc = 0;
      for (int64_t k = k0; k < k1; ++k) {
        const float v = plane[k];
        fs += v;
        fq += v * v;
        fc += v != 0;
      }
      s += fs;
      q += fq;
      c += fc;
    }
    bsum[static_cast<size_t>(b)] = s;
    bsq[static_cast<size_t>(b)] = q;
    bcnt[static_cast<size_t>(b)] = c;
  }

  void splat_integer() {
    std::vector<uint8_t>& hit = scratch.hit;
    // Tasks own runs of `chunk` bin planes and read each event once: an event of bin tb adds
    // (1 - ft) to plane tb and ft to plane tb + 1 when the task owns them. Every plane still receives
    // its contributions in event order (bin b - 1's events, then bin b's), so the sums do not depend
    // on the chunking or the thread count.
    // Chunks of planes small enough to stay in cache (~2 MiB), and at least two tasks per thread.
    const int64_t chunk = std::clamp<int64_t>((int64_t{2} << 20) / (HW * 4), 1, std::max<int64_t>(1, B / (2 * num_threads())));
    const int64_t tasks = (B + chunk - 1) / chunk;
    const uint16_t* __restrict X = xs.data();
    const uint16_t* __restrict Y = ys.data();
    const int64_t* __restrict T = ts.data();
    const int8_t* __restrict P = ps.data();
    std::atomic<bool> failed{false};
    parallel_for(0, tasks, 1, [&, X, Y, T, P](int64_t k0, int64_t k1) {
      for (int64_t k = k0; k < k1; ++k) {
        const int64_t b0 = k * chunk, b1 = std::min<int64_t>(B, b0 + chunk);
        std::memset(g + b0 * HW, 0, static_cast<size_t>((b1 - b0) * HW) * sizeof(float));
        float* __restrict pl = g;
        uint8_t* hm = hit.data();
        const double org = tm.origin, sc = tm.scale;
        const int64_t w = W, hw = HW;
        auto tfrac = [&](int64_t i, int64_t* tb) {
          const double tn = (static_cast<double>(T[i]) - org) * sc;
          *tb = static_cast<int>(tn);
          return static_cast<float>(tn - static_cast<double>(*tb));
        };
        const int64_t h = H;
        // Nothing is written for an event that fails a check (bounds, time order, its bin); the
        // whole input is then validated again to name it.
        auto valid = [&](int64_t i, int64_t tb, int64_t lo, int64_t hi) {
          return X[i] < w && Y[i] < h && (i == 0 || T[i] >= T[i - 1]) && tb >= lo && tb <= hi;
        };
        // Events of bin b0 - 1: only their share of plane b0.
        for (int64_t i = b0 > 0 ? first[static_cast<size_t>(b0) - 1] : 0; i < first[static_cast<size_t>(b0)]; ++i) {
          int64_t tb;
          const float ft = tfrac(i, &tb);
          if (!valid(i, tb, b0 - 1, b0 - 1)) {
            failed.store(true, std::memory_order_relaxed);
            break;
          }
          pl[b0 * hw + static_cast<int64_t>(Y[i]) * w + X[i]] += ft * static_cast<float>(P[i]);
        }
        // Events of bins b0 .. b1 - 2: both planes are ours. Blocks of events: the time and index
        // arithmetic first (a loop the compiler vectorises), then the scattered adds.
        constexpr int64_t kBlock = 256;
        alignas(64) int64_t idx[kBlock];
        alignas(64) float w0[kBlock], w1[kBlock];
        for (int64_t i0 = first[static_cast<size_t>(b0)], ie = first[static_cast<size_t>(b1) - 1]; i0 < ie; i0 += kBlock) {
          const int64_t m = std::min(kBlock, ie - i0);
          for (int64_t j = 0; j < m; ++j) {
            const int64_t i = i0 + j;
            const double tn = (static_cast<double>(T[i]) - org) * sc;
            const int64_t tb = static_cast<int64_t>(tn);
            const float ft = static_cast<float>(tn - static_cast<double>(tb));
            const float pv = static_cast<float>(P[i]);
            idx[j] = tb * hw + static_cast<int64_t>(Y[i]) * w + X[i];
            w0[j] = (1 - ft) * pv;
            w1[j] = ft * pv;
          }
          // Checks in their own loop (also vectorised): coordinates, time order, plane in range.
          int ok = 1;
          const int64_t lo = b0 * hw, hi = (b1 - 1) * hw;
          for (int64_t j = 0; j < m; ++j) {
            const int64_t i = i0 + j;
            ok &= (X[i] < w) & (Y[i] < h) & (idx[j] >= lo) & (idx[j] < hi);
          }
          for (int64_t i = std::max<int64_t>(i0, 1); i < i0 + m; ++i) ok &= T[i] >= T[i - 1];
          if (!ok) {
            failed.store(true, std::memory_order_relaxed);
            break;
          }
          for (int64_t j = 0; j < m; ++j) {
            pl[idx[j]] += w0[j];
            pl[idx[j] + hw] += w1[j];
          }
          for (int64_t j = 0; j < m; ++j) {
            const int64_t i = i0 + j;
            std::atomic_ref<uint8_t>(hm[static_cast<int64_t>(Y[i]) * w + X[i]]).store(1, std::memory_order_relaxed);
          }
        }
        // Events of bin b1 - 1: plane b1 belongs to the next task (or does not exist).
        for (int64_t i = first[static_cast<size_t>(b1) - 1]; i < first[static_cast<size_t>(b1)]; ++i) {
          int64_t tb;
          const float ft = tfrac(i, &tb);
          if (!valid(i, tb, b1 - 1, b1 - 1)) {
            failed.store(true, std::memory_order_relaxed);
            break;
          }
          const int64_t pix = static_cast<int64_t>(Y[i]) * w + X[i];
          pl[(b1 - 1) * hw + pix] += (1 - ft) * static_cast<float>(P[i]);
          std::atomic_ref<uint8_t>(hm[pix]).store(1, std::memory_order_relaxed);
        }
        if (dense)
          for (int64_t b = b0; b < b1; ++b) plane_stats(b);
      }
    });
    if (failed.load()) {
      validate();
      fail("voxel_grid", "internal error: the splat rejected an event that validation accepts");
    }
  }

  void splat_float() {
    std::vector<uint8_t>& hit = scratch.hit;
    std::vector<uint8_t>& touched = scratch.touched;
    // Float coordinates: one task per bin plane, bilinear in x and y.
    parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        float* plane = g + b * HW;
        std::memset(plane, 0, static_cast<size_t>(HW) * sizeof(float));
        const int64_t i0 = b > 0 ? first[static_cast<size_t>(b) - 1] : 0, i1 = first[static_cast<size_t>(b) + 1];
        for (int64_t i = i0; i < i1; ++i) {
          const size_t k = static_cast<size_t>(i);
          const double tn = (static_cast<double>(ts[k]) - tm.origin) * tm.scale;
          const int tb = static_cast<int>(tn);
          const float ft = static_cast<float>(tn - tb);
          const float wt = (tb == b ? 1 - ft : ft) * static_cast<float>(ps[k]);
          const int x0 = static_cast<int>(xs[k]), y0 = static_cast<int>(ys[k]);
          const float fx = static_cast<float>(xs[k] - x0), fy = static_cast<float>(ys[k] - y0);
          for (int dy = 0; dy < 2; ++dy) {
            const int yy = y0 + dy;
            if (yy >= H) continue;
            for (int dx = 0; dx < 2; ++dx) {
              const int xx = x0 + dx;
              if (xx >= W) continue;
              const float ws = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
              if (ws == 0) continue;
              const int64_t pix = static_cast<int64_t>(yy) * W + xx;
              plane[pix] += wt * ws;
              std::atomic_ref<uint8_t>(touched[static_cast<size_t>(pix)]).store(1, std::memory_order_relaxed);
            }
          }
          if (tb == b) std::atomic_ref<uint8_t>(hit[static_cast<size_t>(static_cast<int64_t>(y0) * W + x0)]).store(1, std::memory_order_relaxed);
        }
        if (dense) plane_stats(b);
      }
    });
  }

  void mark_events_past_last_bin() {
    std::vector<uint8_t>& hit = scratch.hit;
    // Events past the last bin's range still mark the mask (kWindow allows none; guard anyway).
    for (int64_t i = first[static_cast<size_t>(B)]; i < n; ++i) {
      const size_t k = static_cast<size_t>(i);
      if constexpr (!kFloat)
        if (xs[k] >= W || ys[k] >= H || (i > 0 && ts[k] < ts[k - 1])) validate();
      hit[static_cast<size_t>(static_cast<int64_t>(ys[k]) * W + static_cast<int64_t>(xs[k]))] = 1;
    }
  }

  // The touched pixels in increasing order (fixed-order reductions over them).
  void touched_pixels() {
    const std::vector<uint8_t>& tmask = kFloat ? scratch.touched : scratch.hit;
    std::vector<int64_t>& active = scratch.active;
    active.clear();
    for (int64_t k = 0; k < HW; ++k)
      if (tmask[static_cast<size_t>(k)]) active.push_back(k);
  }

  void sparse_stats() {
    const std::vector<int64_t>& active = scratch.active;
      parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
        for (int64_t b = b0; b < b1; ++b) {
          const float* __restrict plane = g + b * HW;
          double s = 0, q = 0;
          int64_t c = 0;
          for (int64_t pix : active) {
            const float v = plane[pix];
            if (v != 0) {
              s += v;
              q += static_cast<double>(v) * v;
              ++c;
            }
          }
          bsum[static_cast<size_t>(b)] = s;
          bsq[static_cast<size_t>(b)] = q;
          bcnt[static_cast<size_t>(b)] = c;
        }
      });
  }

  // Mean and unbiased standard deviation over the non-zero voxels, from the per-plane sums in order.
  std::pair<double, double> moments() const {
    double s = 0, q = 0;
    int64_t c = 0;
    for (int b = 0; b < B; ++b) {
      s += bsum[static_cast<size_t>(b)];
      q += bsq[static_cast<size_t>(b)];
      c += bcnt[static_cast<size_t>(b)];
    }
    const double mean = c ? s / c : 0.0;
    const double var = c > 1 ? std::max(0.0, (q - c * mean * mean) / (c - 1)) : 0.0;
    return {mean, std::sqrt(var)};
  }

  void normalise(double mean, double sd, int64_t c) {
    const std::vector<int64_t>& active = scratch.active;
    if (o.normalise && c > 0) {
      const float m = static_cast<float>(mean), inv = sd > 0 ? static_cast<float>(1.0 / sd) : 1.f;
      parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
        for (int64_t b = b0; b < b1; ++b) {
          float* __restrict plane = g + b * HW;
          const float mm = m, ii = inv;  // locals: the captures would otherwise block vectorisation
          const int64_t len = HW;
          if (dense) {
            for (int64_t k = 0; k < len; ++k) plane[k] = plane[k] != 0 ? (plane[k] - mm) * ii : 0.f;
          } else {
            for (int64_t pix : active)
              if (plane[pix] != 0) plane[pix] = (plane[pix] - m) * inv;
          }
        }
      });
    }
  }

  void mask_and_stats(double mean, double sd, VoxelGridStats* stats) {
    const std::vector<uint8_t>& hit = scratch.hit;
    const std::vector<int64_t>& active = scratch.active;
    int64_t nhit = 0;
    std::vector<int64_t>& hit_list = scratch.hit_list;
    hit_list.clear();
    if (kFloat) {
      for (int64_t k = 0; k < HW; ++k)
        if (hit[static_cast<size_t>(k)]) hit_list.push_back(k);
    }
    const std::vector<int64_t>& hits = kFloat ? hit_list : active;
    nhit = static_cast<int64_t>(hits.size());
    if (o.mask_channel) {
      float* mk = g + static_cast<int64_t>(B) * HW;
      for (int64_t k : hits) mk[k] = 1.f;
    }
    if (stats) {
      VoxelGridStats& st = *stats;
      st = VoxelGridStats();
      st.events = n;
      st.active_pixels = nhit;
      st.mean = mean;
      st.stddev = sd;
      st.tiles_x = (W + o.tile - 1) / o.tile;
      st.tiles_y = (H + o.tile - 1) / o.tile;
      std::vector<uint8_t> tl(static_cast<size_t>(st.tiles_x) * st.tiles_y, 0);
      for (int64_t k : hits) tl[static_cast<size_t>((k / W) / o.tile * st.tiles_x + (k % W) / o.tile)] = 1;
      for (size_t k = 0; k < tl.size(); ++k)
        if (tl[k]) st.active_tiles.push_back(static_cast<int32_t>(k));
      st.active_pixel_fraction = static_cast<double>(nhit) / static_cast<double>(HW);
      st.active_tile_fraction = static_cast<double>(st.active_tiles.size()) / static_cast<double>(tl.size());
    }
  }
};

template <class C>
Tensor build(const C& xs, const C& ys, const std::vector<int64_t>& ts, const std::vector<int8_t>& ps, int W, int H,
             const VoxelGridOptions& o, VoxelGridStats* stats) {
  o.check();
  if (W <= 0 || H <= 0) fail("voxel_grid", "unknown sensor geometry ", W, "x", H);
  // Scratch kept per calling thread: fresh multi-MB vectors would cost a page fault per 4 KiB on
  // every call (a third of the time at 1280x720).
  thread_local Scratch scratch;
  GridBuild<C> gb(xs, ys, ts, ps, W, H, o, scratch);
  if constexpr (GridBuild<C>::kFloat) gb.validate();
  // The events must lie in the window (sorted order, checked below, makes the ends enough).
  if (o.time == TimeNormalisation::kWindow && gb.n > 0 && (ts.front() < o.t0 || ts.back() >= o.t1))
    fail("voxel_grid", "events span [", ts.front(), ", ", ts.back(), "] us, outside the window [", o.t0, ", ", o.t1,
         ")");
  gb.bin_ranges();
  // Uninitialised: each task zeroes its own planes just before splatting into them (in parallel,
  // and the planes are then in cache).
  const int C_out = gb.B + (o.mask_channel ? 1 : 0);
  Tensor out = Tensor::empty({C_out, H, W});
  gb.g = out.data();
  if (o.mask_channel) std::memset(gb.g + static_cast<int64_t>(gb.B) * gb.HW, 0, static_cast<size_t>(gb.HW) * sizeof(float));
  scratch.hit.assign(static_cast<size_t>(gb.HW), 0);
  if constexpr (GridBuild<C>::kFloat) scratch.touched.assign(static_cast<size_t>(gb.HW), 0);
  // Many events per pixel: the planes end up dense, and their statistics are taken by sweeping each
  // plane right after its splat, while it is still in cache. Few events: gather over the touched
  // pixels afterwards. Which path runs depends only on (n, H, W), so results stay deterministic.
  gb.dense = gb.n * 4 > gb.HW;
  if constexpr (GridBuild<C>::kFloat) gb.splat_float();
  else gb.splat_integer();
  gb.mark_events_past_last_bin();
  gb.touched_pixels();
  if (!gb.dense) gb.sparse_stats();
  const auto [mean, sd] = gb.moments();
  int64_t c = 0;
  for (int64_t v : gb.bcnt) c += v;
  gb.normalise(mean, sd, c);
  gb.mask_and_stats(mean, sd, stats);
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
