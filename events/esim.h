#pragma once
// ESIM-style event simulation (Rebecq et al., CoRL 2018): per-pixel log intensity L = log(I + eps)
// sampled from a renderer; an event fires at every crossing of the pixel's reference level by its
// contrast threshold (C+ up, C- down, each varying per pixel), with the crossing time interpolated
// linearly between render samples. The step between samples adapts so that no pixel's L moves by
// more than max_change * min(C) between them (a sample that violates it is re-rendered closer,
// down to min_dt_us). "No pixel" is taken as the change_quantile of the pixels: a sharp occlusion
// edge steps a pixel's L at once whatever the step (CPU renders sample pixels at a few points),
// and bounding those would stall the simulation at min_dt_us; the caller's step_limit (e.g. from
// the camera's speed) bounds the geometric motion per step instead. Refractory period per pixel (the event is dropped, the reference still
// moves), shot-noise events and hot pixels. Time in integer microseconds; polarity +1 / -1.
// Deterministic: all randomness derives from `seed`, the work partition is fixed.
#include <cstdint>
#include <functional>

#include "events/event_stream.h"

namespace evn::events {

struct EsimOptions {
  double contrast_pos = 0.25, contrast_neg = 0.25;  // nominal thresholds in log intensity
  double contrast_sigma = 0.03;                     // per-pixel std of both thresholds
  double contrast_min = 0.05;                       // floor after the variation
  double log_eps = 0.01;                            // L = log(I + eps), I linear in [0, 1] (dark floor)
  int64_t refractory_us = 100;
  double max_change = 1.0;                          // adaptive-sampling bound, in units of min(C)
  double change_quantile = 0.995;                   // fraction of pixels the bound applies to
  int64_t min_dt_us = 20, max_dt_us = 5000, initial_dt_us = 1000;
  double noise_rate_hz = 0.05;                      // shot-noise events per pixel per second
  double hot_pixel_fraction = 2e-5;                 // of all pixels (at least one when > 0)
  double hot_pixel_rate_hz = 20;
  uint64_t seed = 0;
  void check() const;
};

struct EsimStats {
  int64_t renders = 0, rejected = 0, at_min_step = 0;  // rejected: re-rendered with a shorter step
  int64_t signal_events = 0, noise_events = 0, hot_events = 0, refractory_dropped = 0;
  double max_change_accepted = 0;  // largest change_quantile of |dL| between accepted samples
};

// Renders linear intensity [0, 1] at time t (microseconds) into out[H * W] (row-major).
using IntensityRenderer = std::function<void(int64_t t_us, float* out)>;

class EventSimulator {
 public:
  EventSimulator(int width, int height, const EsimOptions& o);
  // Simulates [t0_us, t1_us): the first call renders t0 to set the reference levels; later calls
  // continue from where the previous one ended (t0_us must equal it). Appends to out (sorted by t,
  // then y, x). progress(fraction) is called after each accepted sample when given.
  // step_limit(t) (optional) caps the step starting at t, in microseconds.
  void run(const IntensityRenderer& render, int64_t t0_us, int64_t t1_us, EventStream* out,
           const std::function<void(double)>& progress = nullptr,
           const std::function<int64_t(int64_t)>& step_limit = nullptr);
  const EsimStats& stats() const { return stats_; }
  // Per-pixel thresholds (for tests).
  const std::vector<float>& contrast_pos() const { return cp_; }
  const std::vector<float>& contrast_neg() const { return cn_; }
  const std::vector<int32_t>& hot_pixels() const { return hot_; }

 private:
  int w_, h_;
  EsimOptions o_;
  EsimStats stats_;
  std::vector<float> cp_, cn_, ref_, lprev_, lnext_, scratch_;
  std::vector<int64_t> last_;  // last emitted event per pixel (us), INT64_MIN / 2 before any
  std::vector<int32_t> hot_;
  bool started_ = false;
  int64_t t_ = 0, dt_ = 0;
  uint64_t interval_ = 0;  // counts accepted intervals (noise seeds)
  void to_log(const float* in, float* out) const;
};

}  // namespace evn::events
