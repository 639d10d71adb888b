#include "events/esim.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <tuple>

#include "core/error.h"
#include "core/parallel.h"
#include "core/rng.h"

namespace evn::events {

void EsimOptions::check() const {
  if (!(contrast_pos > 0 && contrast_neg > 0 && contrast_sigma >= 0 && contrast_min > 0 && log_eps > 0 &&
        refractory_us >= 0 && max_change > 0 && min_dt_us >= 1 && max_dt_us >= min_dt_us && initial_dt_us >= min_dt_us &&
        change_quantile > 0 && change_quantile <= 1 && noise_rate_hz >= 0 && hot_pixel_fraction >= 0 && hot_pixel_fraction <= 1 && hot_pixel_rate_hz >= 0))
    fail("esim", "invalid options: C+ ", contrast_pos, ", C- ", contrast_neg, ", sigma ", contrast_sigma, ", dt [",
         min_dt_us, ", ", max_dt_us, "] us, noise ", noise_rate_hz, " Hz, hot fraction ", hot_pixel_fraction);
}

namespace {

struct Ev {
  int64_t t;
  uint16_t x, y;
  int8_t p;
};

int64_t poisson(Rng& rng, double lambda) {
  if (lambda <= 0) return 0;
  if (lambda > 50) return std::max<int64_t>(0, std::llround(lambda + std::sqrt(lambda) * rng.normal()));
  const double L = std::exp(-lambda);
  int64_t k = 0;
  double p = 1;
  for (;;) {
    p *= rng.uniform();
    if (p <= L) return k;
    ++k;
  }
}

uint64_t mix(uint64_t a, uint64_t b) {  // splitmix64 of a combined key: independent noise streams
  uint64_t z = a * 0x9E3779B97F4A7C15ULL + b + 0x632BE59BD9B4E019ULL;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

}  // namespace

EventSimulator::EventSimulator(int width, int height, const EsimOptions& o) : w_(width), h_(height), o_(o) {
  o_.check();
  if (w_ <= 0 || h_ <= 0 || w_ > 65535 || h_ > 65535) fail("esim", "invalid sensor size ", w_, "x", h_);
  const size_t n = static_cast<size_t>(w_) * h_;
  cp_.resize(n);
  cn_.resize(n);
  Rng rng(mix(o_.seed, 1));
  for (size_t i = 0; i < n; ++i) {
    cp_[i] = static_cast<float>(std::max(o_.contrast_min, o_.contrast_pos + o_.contrast_sigma * rng.normal()));
    cn_[i] = static_cast<float>(std::max(o_.contrast_min, o_.contrast_neg + o_.contrast_sigma * rng.normal()));
  }
  if (o_.hot_pixel_fraction > 0) {
    const size_t k = std::max<size_t>(1, static_cast<size_t>(std::llround(o_.hot_pixel_fraction * static_cast<double>(n))));
    Rng hr(mix(o_.seed, 2));
    while (hot_.size() < std::min(k, n)) {
      const int32_t p = static_cast<int32_t>(hr.below(n));
      if (std::find(hot_.begin(), hot_.end(), p) == hot_.end()) hot_.push_back(p);
    }
    std::sort(hot_.begin(), hot_.end());
  }
  ref_.resize(n);
  lprev_.resize(n);
  lnext_.resize(n);
  scratch_.resize(n);
  last_.assign(n, INT64_MIN / 2);
}

void EventSimulator::to_log(const float* in, float* out) const {
  const float eps = static_cast<float>(o_.log_eps);
  const int64_t n = static_cast<int64_t>(w_) * h_;
  parallel_for(0, n, 1 << 14, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i) out[i] = std::log(std::max(0.f, in[i]) + eps);
  });
}

void EventSimulator::run(const IntensityRenderer& render, int64_t t0, int64_t t1, EventStream* out,
                         const std::function<void(double)>& progress, const std::function<int64_t(int64_t)>& step_limit) {
  if (t1 < t0) fail("esim", "window [", t0, ", ", t1, ") us runs backwards");
  if (!started_) {
    render(t0, scratch_.data());
    ++stats_.renders;
    to_log(scratch_.data(), lprev_.data());
    ref_ = lprev_;
    started_ = true;
    t_ = t0;
    dt_ = o_.initial_dt_us;
  } else if (t0 != t_) {
    fail("esim", "run continues at ", t_, " us, asked to start at ", t0, " us");
  }
  out->width = w_;
  out->height = h_;
  const int64_t n = static_cast<int64_t>(w_) * h_;
  const float cmin = static_cast<float>(std::max(o_.contrast_min, std::min(o_.contrast_pos, o_.contrast_neg) -
                                                                      2 * o_.contrast_sigma));
  const double limit = o_.max_change * cmin;
  std::vector<std::vector<Ev>> rows(static_cast<size_t>(h_));
  std::vector<int64_t> row_dropped(static_cast<size_t>(h_));
  std::vector<Ev> all;
  // |dL| histogram over [0, 4 limit) in kBins bins (+ overflow): integer counts in fixed blocks, so
  // the quantile is exact and independent of the thread count.
  constexpr int kBins = 64;
  const double bin_w = 4 * limit / kBins;
  const int64_t allowed = static_cast<int64_t>(std::floor((1.0 - o_.change_quantile) * static_cast<double>(n)));
  const int64_t nblk = (n + (1 << 15) - 1) >> 15;
  std::vector<std::array<int64_t, kBins + 1>> hist(static_cast<size_t>(nblk));
  auto quantile_change = [&]() {
    parallel_for(0, nblk, 1, [&](int64_t a, int64_t b) {
      for (int64_t k = a; k < b; ++k) {
        std::array<int64_t, kBins + 1>& h = hist[static_cast<size_t>(k)];
        h.fill(0);
        for (int64_t i = k << 15, e = std::min(n, (k + 1) << 15); i < e; ++i) {
          const double d = std::abs(static_cast<double>(lnext_[i]) - lprev_[i]);
          ++h[static_cast<size_t>(std::min<double>(kBins, std::floor(d / bin_w)))];
        }
      }
    });
    std::array<int64_t, kBins + 1> tot{};
    for (const auto& h : hist)
      for (int b = 0; b <= kBins; ++b) tot[static_cast<size_t>(b)] += h[static_cast<size_t>(b)];
    // Smallest bin edge with at most `allowed` pixels above it.
    int64_t above = n;
    for (int b = 0; b <= kBins; ++b) {
      above -= tot[static_cast<size_t>(b)];
      if (above <= allowed) return b == kBins ? 8 * limit : (b + 1) * bin_w;
    }
    return 8 * limit;
  };
  while (t_ < t1) {
    int64_t cap = t1 - t_;
    if (step_limit) cap = std::min(cap, std::max<int64_t>(o_.min_dt_us, step_limit(t_)));
    int64_t dt = std::min(dt_, cap);
    double change = 0;
    for (;;) {
      render(t_ + dt, scratch_.data());
      ++stats_.renders;
      to_log(scratch_.data(), lnext_.data());
      change = quantile_change();
      if (change <= limit || dt <= o_.min_dt_us) break;
      ++stats_.rejected;
      dt = std::max<int64_t>(o_.min_dt_us, static_cast<int64_t>(static_cast<double>(dt) * 0.8 * limit / change));
    }
    if (change > limit) ++stats_.at_min_step;
    stats_.max_change_accepted = std::max(stats_.max_change_accepted, change);
    const int64_t ta = t_, tb = t_ + dt;
    // Threshold crossings, row by row (each row's events in their own buffer: deterministic).
    parallel_for(0, h_, 8, [&](int64_t y0, int64_t y1) {
      for (int64_t y = y0; y < y1; ++y) {
        std::vector<Ev>& ev = rows[static_cast<size_t>(y)];
        ev.clear();
        int64_t dropped = 0;
        for (int x = 0; x < w_; ++x) {
          const size_t i = static_cast<size_t>(y * w_ + x);
          const float L0 = lprev_[i], L1 = lnext_[i], d = L1 - L0;
          if (d == 0) continue;
          float ref = ref_[i];
          const float c = d > 0 ? cp_[i] : cn_[i];
          const float sgn = d > 0 ? 1.f : -1.f;
          while (sgn * (L1 - ref) >= c) {
            ref += sgn * c;
            const double frac = std::clamp(static_cast<double>(ref - L0) / d, 0.0, 1.0);
            const int64_t tc = ta + std::llround(frac * static_cast<double>(dt));
            if (tc - last_[i] < o_.refractory_us) {
              ++dropped;
              continue;
            }
            last_[i] = tc;
            ev.push_back({tc, static_cast<uint16_t>(x), static_cast<uint16_t>(y), static_cast<int8_t>(sgn)});
          }
          ref_[i] = ref;
        }
        row_dropped[static_cast<size_t>(y)] = dropped;
      }
    });
    all.clear();
    for (int y = 0; y < h_; ++y) {
      all.insert(all.end(), rows[static_cast<size_t>(y)].begin(), rows[static_cast<size_t>(y)].end());
      stats_.refractory_dropped += row_dropped[static_cast<size_t>(y)];
    }
    stats_.signal_events += static_cast<int64_t>(all.size());
    // Noise: shot noise uniform over the sensor, and hot pixels; seeded by the interval index.
    Rng nr(mix(o_.seed, 1000 + interval_));
    const double span_s = static_cast<double>(dt) * 1e-6;
    const int64_t shots = poisson(nr, o_.noise_rate_hz * static_cast<double>(n) * span_s);
    for (int64_t k = 0; k < shots; ++k) {
      const int64_t pix = static_cast<int64_t>(nr.below(static_cast<uint64_t>(n)));
      all.push_back({ta + static_cast<int64_t>(nr.below(static_cast<uint64_t>(dt))), static_cast<uint16_t>(pix % w_),
                     static_cast<uint16_t>(pix / w_), static_cast<int8_t>(nr.below(2) ? 1 : -1)});
    }
    stats_.noise_events += shots;
    for (int32_t pix : hot_) {
      const int64_t k = poisson(nr, o_.hot_pixel_rate_hz * span_s);
      for (int64_t j = 0; j < k; ++j)
        all.push_back({ta + static_cast<int64_t>(nr.below(static_cast<uint64_t>(dt))), static_cast<uint16_t>(pix % w_),
                       static_cast<uint16_t>(pix / w_), static_cast<int8_t>(nr.below(2) ? 1 : -1)});
      stats_.hot_events += k;
    }
    std::sort(all.begin(), all.end(), [](const Ev& a, const Ev& b) {
      return std::tie(a.t, a.y, a.x, a.p) < std::tie(b.t, b.y, b.x, b.p);
    });
    for (const Ev& e : all) out->push(e.x, e.y, e.t, e.p);
    std::swap(lprev_, lnext_);
    t_ = tb;
    ++interval_;
    // Next step: aim at 80% of the bound, growing at most 2x per sample.
    const double grow = change > 0 ? 0.8 * limit / change : 2.0;
    dt_ = std::clamp<int64_t>(static_cast<int64_t>(static_cast<double>(dt) * std::min(2.0, grow)), o_.min_dt_us, o_.max_dt_us);
    if (progress) progress(static_cast<double>(t_ - t0) / static_cast<double>(std::max<int64_t>(1, t1 - t0)));
  }
}

}  // namespace evn::events
