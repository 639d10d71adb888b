#include "geometry/matching.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/gemm.h"
#include "core/gemm_bf16.h"
#include "core/parallel.h"

namespace evn::geometry {

void MatchOptions::check() const {
  if (!(ratio >= 0 && ratio <= 1) || !(min_similarity >= -2 && min_similarity <= 1))
    fail("match_mnn", "invalid options ratio=", ratio, " (0..1) min_similarity=", min_similarity, " (-2..1)");
}

Matches match_mnn(const Tensor& desc0, const Tensor& desc1, const MatchOptions& o) {
  o.check();
  check_ndim("match_mnn", "desc0", desc0, 2);
  check_ndim("match_mnn", "desc1", desc1, 2);
  if (desc0.dim(1) != desc1.dim(1))
    fail("match_mnn", "descriptor sizes differ: desc0 ", shape_str(desc0.shape()), ", desc1 ", shape_str(desc1.shape()));
  const int64_t N = desc0.dim(0), M = desc1.dim(0), D = desc0.dim(1);
  Matches out;
  if (N == 0 || M == 0) return out;
  Tensor sim = Tensor::empty({N, M});
  if (o.bf16) gemm_bf16_nt(N, M, D, desc0.data(), D, desc1.data(), D, sim.data(), M);
  else gemm(Trans::kNo, Trans::kYes, N, M, D, 1.f, desc0.data(), D, desc1.data(), D, 0.f, sim.data(), M);
  // Row best (and second best for the ratio test), then column best: both partition their output.
  std::vector<int32_t> best0(static_cast<size_t>(N)), best1(static_cast<size_t>(M));
  std::vector<float> s0(static_cast<size_t>(N)), second0(static_cast<size_t>(N));
  // Branch-free loops so they vectorise; ties resolve to the lowest index in both directions.
  const bool need_second = o.ratio > 0;
  parallel_for(0, N, 64, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i) {
      const float* r = sim.data() + i * M;
      float b1 = r[0];
      for (int64_t j = 1; j < M; ++j) b1 = std::max(b1, r[j]);
      int64_t j1 = 0;
      while (r[j1] != b1) ++j1;
      float b2 = -std::numeric_limits<float>::infinity();
      if (need_second) {
        for (int64_t j = 0; j < M; ++j) b2 = std::max(b2, j == j1 ? -std::numeric_limits<float>::infinity() : r[j]);
      }
      best0[static_cast<size_t>(i)] = static_cast<int32_t>(j1);
      s0[static_cast<size_t>(i)] = b1;
      second0[static_cast<size_t>(i)] = b2;
    }
  });
  parallel_for(0, M, 256, [&](int64_t a, int64_t b) {
    const int64_t L = b - a;
    std::vector<float> bv(sim.data() + a, sim.data() + b);
    std::vector<int32_t> bi(static_cast<size_t>(L), 0);
    for (int64_t i = 1; i < N; ++i) {
      const float* r = sim.data() + i * M + a;
      const int32_t ii = static_cast<int32_t>(i);
      for (int64_t j = 0; j < L; ++j) {
        const bool g = r[j] > bv[static_cast<size_t>(j)];
        bv[static_cast<size_t>(j)] = g ? r[j] : bv[static_cast<size_t>(j)];
        bi[static_cast<size_t>(j)] = g ? ii : bi[static_cast<size_t>(j)];
      }
    }
    std::copy(bi.begin(), bi.end(), best1.begin() + a);
  });
  for (int64_t i = 0; i < N; ++i) {
    const int32_t j = best0[static_cast<size_t>(i)];
    if (best1[static_cast<size_t>(j)] != i) continue;
    const float s = s0[static_cast<size_t>(i)];
    if (s < o.min_similarity) continue;
    if (o.ratio > 0 && M > 1) {
      const double d1 = std::sqrt(std::max(0.0, 2.0 - 2.0 * s));
      const double d2 = std::sqrt(std::max(0.0, 2.0 - 2.0 * second0[static_cast<size_t>(i)]));
      if (!(d1 < o.ratio * d2)) continue;
    }
    out.idx0.push_back(static_cast<int32_t>(i));
    out.idx1.push_back(j);
    out.similarity.push_back(s);
  }
  return out;
}

}  // namespace evn::geometry
