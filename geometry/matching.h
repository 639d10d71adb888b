#pragma once
// Mutual nearest-neighbour matching of L2-normalised descriptors: desc0 [N,D], desc1 [M,D]
// (rows are descriptors), similarity = dot product, computed by one GEMM.
#include <cstdint>
#include <vector>

#include "core/tensor.h"

namespace evn::geometry {

struct MatchOptions {
  double ratio = 0.0;           // Lowe ratio on distances d1/d2 < ratio (0: off); d = sqrt(2 - 2 s)
  double min_similarity = -2.0; // keep matches with similarity >= this (-2: off)
  // Similarities from bfloat16-rounded descriptors with float accumulation (AVX512_BF16, about 2x
  // faster; |error| ~1e-3 on unit vectors, so near-ties may resolve differently than in float).
  bool bf16 = false;
  void check() const;
};

struct Matches {
  std::vector<int32_t> idx0, idx1;  // idx0[k] in desc0 matches idx1[k] in desc1, sorted by idx0
  std::vector<float> similarity;
  size_t size() const { return idx0.size(); }
};

Matches match_mnn(const Tensor& desc0, const Tensor& desc1, const MatchOptions& o = {});

}  // namespace evn::geometry
