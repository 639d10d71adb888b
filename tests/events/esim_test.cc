// ESIM-style event simulation against an analytic case (a moving step edge), plus noise, hot
// pixels, refractory period, ordering and determinism.
#include <gtest/gtest.h>

#include <cmath>

#include "core/error.h"
#include "core/parallel.h"
#include "events/esim.h"

using namespace evn;
using namespace evn::events;

namespace {

constexpr int kW = 64, kH = 8;
constexpr double kLo = 0.1, kHi = 0.8, kV = 400.0, kX0 = 10.0;  // edge speed px/s, start column

// A vertical edge moving right at kV px/s: bright on its left, a one-pixel linear ramp.
void edge_image(int64_t t_us, float* out) {
  const double xe = kX0 + kV * static_cast<double>(t_us) * 1e-6;
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const double f = std::clamp(xe - x + 0.5, 0.0, 1.0);
      out[y * kW + x] = static_cast<float>(kLo + (kHi - kLo) * f);
    }
}

EsimOptions clean(double c) {
  EsimOptions o;
  o.contrast_pos = o.contrast_neg = c;
  o.contrast_sigma = 0;
  o.refractory_us = 0;
  o.noise_rate_hz = 0;
  o.hot_pixel_fraction = 0;
  return o;
}

}  // namespace

// Every pixel the edge sweeps goes from log(lo + eps) to log(hi + eps): floor(dL / C) positive
// events, each at the time the analytic L crosses ref + k C (to within the sampling step).
TEST(Esim, MovingEdgeGivesTheAnalyticCountsPolaritiesAndTimes) {
  const double C = 0.3;
  EsimOptions o = clean(C);
  EventSimulator sim(kW, kH, o);
  EventStream ev;
  const int64_t T = 100'000;  // the edge moves from x 10 to x 50
  sim.run(edge_image, 0, T, &ev);
  ev.check("esim");
  const double dL = std::log(kHi + o.log_eps) - std::log(kLo + o.log_eps);
  const int per_pixel = static_cast<int>(std::floor(dL / C));
  ASSERT_EQ(per_pixel, 6);
  std::vector<int> count(kW * kH, 0);
  double worst_dt = 0;
  for (size_t i = 0; i < ev.size(); ++i) {
    EXPECT_EQ(ev.p[i], 1) << "event " << i;
    const int x = ev.x[i], y = ev.y[i];
    const int k = ++count[y * kW + x];
    if (x >= 11 && x <= 49) {
      // L crosses L_lo + k C when the ramp fraction is f_k: the edge is then at x - 0.5 + f_k.
      const double fk = (std::exp(std::log(kLo + o.log_eps) + k * C) - o.log_eps - kLo) / (kHi - kLo);
      const double tk = (x - 0.5 + fk - kX0) / kV * 1e6;
      worst_dt = std::max(worst_dt, std::abs(static_cast<double>(ev.t[i]) - tk));
    }
  }
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      if (x >= 11 && x <= 49) {
        EXPECT_EQ(count[y * kW + x], per_pixel) << x << "," << y;
      }
      if (x < 10 || x > 50) {
        EXPECT_EQ(count[y * kW + x], 0) << x << "," << y;
      }
    }
  EXPECT_LT(worst_dt, 400.0) << "event times off the analytic crossing by up to " << worst_dt << " us";
  // The adaptive step kept |dL| per sample under C (the edge's ramp is 1 px, 2.5 ms wide).
  EXPECT_LE(sim.stats().max_change_accepted, o.max_change * C + 1e-6);
  EXPECT_GT(sim.stats().renders, 40);
}

TEST(Esim, EdgeMovingBackGivesNegativeEventsAndRunsContinue) {
  EsimOptions o = clean(0.3);
  EventSimulator sim(kW, kH, o);
  EventStream ev;
  // Forward 50 ms, then continue the run for the next 50 ms with the edge moving back.
  auto img = [](int64_t t, float* out) { edge_image(t <= 50'000 ? t : 100'000 - t, out); };
  sim.run(img, 0, 50'000, &ev);
  const size_t first = ev.size();
  sim.run(img, 50'000, 100'000, &ev);
  ev.check("esim");
  size_t pos = 0;
  std::vector<int> neg(kW * kH, 0);
  for (size_t i = 0; i < ev.size(); ++i) {
    if (ev.p[i] > 0) {
      ++pos;
      EXPECT_LT(i, first) << "a positive event after the edge turned";
    } else {
      ++neg[ev.y[i] * kW + ev.x[i]];
    }
  }
  EXPECT_EQ(pos, first);
  // Going back, a swept pixel's reference (left at L_lo + 6 C) steps down through L_lo + 5 C ..
  // L_lo + 1 C, and reaches L_lo + 0 C only if L returns exactly to L_lo (rounding decides): 5 or 6.
  for (int y = 0; y < kH; ++y)
    for (int x = 11; x <= 29; ++x) {
      EXPECT_GE(neg[y * kW + x], 5) << x << "," << y;
      EXPECT_LE(neg[y * kW + x], 6) << x << "," << y;
    }
  EXPECT_THROW(sim.run(img, 10, 20, &ev), Error);  // must continue where it stopped
}

TEST(Esim, NoiseHotPixelsRefractoryAndDeterminism) {
  auto flat = [](int64_t, float* out) { std::fill(out, out + kW * kH, 0.5f); };
  EsimOptions o = clean(0.3);
  o.noise_rate_hz = 10;
  o.hot_pixel_fraction = 1e-9;  // at least one
  o.hot_pixel_rate_hz = 200;
  o.seed = 3;
  EventSimulator sim(kW, kH, o);
  EventStream ev;
  sim.run(flat, 0, 1'000'000, &ev);
  ev.check("esim noise");
  ASSERT_EQ(sim.hot_pixels().size(), 1u);
  const double want = 10.0 * kW * kH;
  EXPECT_NEAR(static_cast<double>(sim.stats().noise_events), want, 5 * std::sqrt(want));
  EXPECT_NEAR(static_cast<double>(sim.stats().hot_events), 200, 5 * std::sqrt(200.0));
  EXPECT_EQ(sim.stats().signal_events, 0);
  EXPECT_EQ(ev.size(), static_cast<size_t>(sim.stats().noise_events + sim.stats().hot_events));
  // Same seed, other thread count: the same events.
  set_num_threads(1);
  EventSimulator again(kW, kH, o);
  EventStream ev2;
  again.run(flat, 0, 1'000'000, &ev2);
  set_num_threads(0);
  EXPECT_EQ(ev.t, ev2.t);
  EXPECT_EQ(ev.x, ev2.x);
  EXPECT_EQ(ev.p, ev2.p);
  // A refractory period longer than the run: each pixel fires at most once.
  EsimOptions r = clean(0.3);
  r.refractory_us = 1'000'000;
  EventSimulator rs(kW, kH, r);
  EventStream er;
  rs.run(edge_image, 0, 100'000, &er);
  std::vector<int> count(kW * kH, 0);
  for (size_t i = 0; i < er.size(); ++i) EXPECT_LE(++count[er.y[i] * kW + er.x[i]], 1);
  EXPECT_GT(rs.stats().refractory_dropped, 0);
  // Per-pixel threshold variation is seeded and floored.
  EsimOptions v;
  v.contrast_sigma = 0.1;
  v.seed = 9;
  EventSimulator vs(kW, kH, v);
  for (float c : vs.contrast_pos()) EXPECT_GE(c, v.contrast_min);
  EXPECT_NE(vs.contrast_pos()[0], vs.contrast_pos()[1]);
  EsimOptions bad;
  bad.contrast_pos = 0;
  EXPECT_THROW(EventSimulator(kW, kH, bad), Error);
}
