#pragma once
// Generic RANSAC (MSAC scoring, adaptive stopping, local refit of the best model). An Estimator
// provides:
//   using Model = ...;  int sample_size() const;  int num_data() const;
//   int generate(const std::vector<int>& sample, std::vector<Model>* models) const;  // #solutions
//   double residual(const Model& m, int i) const;       // same unit as threshold (e.g. pixels)
//   bool refine(const std::vector<int>& inliers, Model* m) const;  // least squares on inliers
// and optionally, for speed, a batch form the scorer uses when present: squared residuals, +inf
// (never NaN) where the residual is undefined, so no square root per point:
//   void squared_residuals(const Model& m, int begin, int end, double* out) const;
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "core/error.h"
#include "core/rng.h"

namespace evn::geometry {

struct RansacOptions {
  double threshold = 1.0;   // inlier if residual <= threshold
  double confidence = 0.999;
  int max_iterations = 10000;
  int min_iterations = 0;
  void check() const {
    if (!(threshold > 0) || !(confidence > 0 && confidence < 1) || max_iterations < 1 || min_iterations < 0 ||
        min_iterations > max_iterations)
      fail("ransac", "invalid options threshold=", threshold, " confidence=", confidence,
           " max_iterations=", max_iterations, " min_iterations=", min_iterations);
  }
};

struct RansacStats {
  bool success = false;
  int iterations = 0;
  int num_inliers = 0;
  double inlier_ratio = 0;
  std::vector<uint8_t> inlier_mask;
};

// Iterations needed to draw one all-inlier sample with the given confidence:
// ceil(log(1 - confidence) / log(1 - ratio^sample_size)), clamped to [0, max].
inline int ransac_iterations_needed(double inlier_ratio, int sample_size, double confidence, int max_iterations) {
  if (inlier_ratio >= 1) return 1;
  const double p = std::pow(inlier_ratio, sample_size);
  if (p <= 0) return max_iterations;
  const double n = std::log(1 - confidence) / std::log1p(-p);
  return static_cast<int>(std::min<double>(max_iterations, std::ceil(n)));
}

template <class Estimator>
RansacStats ransac(const Estimator& est, const RansacOptions& o, Rng& rng, typename Estimator::Model* best) {
  o.check();
  RansacStats st;
  const int n = est.num_data(), s = est.sample_size();
  if (n < s) return st;  // too few points: a reported failure, not an error
  const double t2 = o.threshold * o.threshold;
  // MSAC cost in chunks; stops early (returning +inf) once it cannot beat `bound`: same result.
  constexpr int kChunk = 128;
  double rbuf[kChunk];
  auto score = [&](const typename Estimator::Model& m, int* inl, double bound) {
    double cost = 0;
    int c = 0;
    for (int i0 = 0; i0 < n; i0 += kChunk) {
      const int i1 = std::min(n, i0 + kChunk);
      if constexpr (requires { est.squared_residuals(m, i0, i1, rbuf); }) {
        est.squared_residuals(m, i0, i1, rbuf);
        for (int i = 0; i < i1 - i0; ++i) {
          const double r2 = rbuf[i];
          c += r2 <= t2;
          cost += std::min(r2, t2);
        }
      } else {
        for (int i = i0; i < i1; ++i) {
          const double r = est.residual(m, i);
          const double r2 = std::isfinite(r) ? r * r : t2;
          c += r2 <= t2;
          cost += std::min(r2, t2);
        }
      }
      if (cost >= bound) return std::numeric_limits<double>::infinity();
    }
    *inl = c;
    return cost;
  };
  double best_cost = std::numeric_limits<double>::infinity();
  int best_inliers = 0, needed = o.max_iterations;
  std::vector<int> sample(static_cast<size_t>(s));
  std::vector<typename Estimator::Model> models;
  int it = 0;
  for (; it < std::max(needed, o.min_iterations) && it < o.max_iterations; ++it) {
    // Sample without replacement (partial Fisher-Yates over a rejection loop: s is tiny).
    for (int k = 0; k < s; ++k) {
      int v;
      do {
        v = static_cast<int>(rng.below(static_cast<uint64_t>(n)));
      } while (std::find(sample.begin(), sample.begin() + k, v) != sample.begin() + k);
      sample[static_cast<size_t>(k)] = v;
    }
    models.clear();
    const int nm = est.generate(sample, &models);
    for (int k = 0; k < nm; ++k) {
      int inl = 0;
      const double cost = score(models[static_cast<size_t>(k)], &inl, best_cost);
      if (cost < best_cost) {
        best_cost = cost;
        best_inliers = inl;
        *best = models[static_cast<size_t>(k)];
        needed = ransac_iterations_needed(static_cast<double>(inl) / n, s, o.confidence, o.max_iterations);
      }
    }
  }
  st.iterations = it;
  if (best_inliers < s) return st;
  // Local optimisation: refit on the inliers while it lowers the cost.
  for (int round = 0; round < 3; ++round) {
    std::vector<int> inl;
    for (int i = 0; i < n; ++i)
      if (est.residual(*best, i) <= o.threshold) inl.push_back(i);
    typename Estimator::Model m = *best;
    if (!est.refine(inl, &m)) break;
    int c = 0;
    const double cost = score(m, &c, best_cost);
    if (!(cost < best_cost)) break;
    best_cost = cost;
    *best = m;
  }
  st.inlier_mask.assign(static_cast<size_t>(n), 0);
  for (int i = 0; i < n; ++i)
    if (est.residual(*best, i) <= o.threshold) {
      st.inlier_mask[static_cast<size_t>(i)] = 1;
      ++st.num_inliers;
    }
  st.inlier_ratio = static_cast<double>(st.num_inliers) / n;
  st.success = st.num_inliers >= s;
  return st;
}

}  // namespace evn::geometry
