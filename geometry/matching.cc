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

namespace {

struct RowBest {
  float best, second;
  int64_t index;
};

// Best (lowest index on ties) and, if asked, second-best value of a row.
RowBest row_best(const float* r, int64_t n, bool need_second) {
  // 16 lanes of vertical maxima (a plain max reduction does not vectorise without fast-math).
  float lane[16];
  for (int l = 0; l < 16; ++l) lane[l] = r[0];
  int64_t j = 0;
  for (; j + 16 <= n; j += 16)
    for (int l = 0; l < 16; ++l) lane[l] = std::max(lane[l], r[j + l]);
  float b1 = lane[0];
  for (int l = 1; l < 16; ++l) b1 = std::max(b1, lane[l]);
  for (; j < n; ++j) b1 = std::max(b1, r[j]);
  int64_t j1 = 0;
  while (r[j1] != b1) ++j1;
  float b2 = -std::numeric_limits<float>::infinity();
  if (need_second)
    for (int64_t j = 0; j < n; ++j) b2 = std::max(b2, j == j1 ? -std::numeric_limits<float>::infinity() : r[j]);
  return {b1, b2, j1};
}

// Column maxima of a rows x cols block (row stride ld); bi = row of the first maximum.
void column_best(const float* t, int64_t ld, int64_t rows, int64_t cols, float* bv, int32_t* bi) {
  std::copy(t, t + cols, bv);
  std::fill(bi, bi + cols, 0);
  for (int64_t i = 1; i < rows; ++i) {
    const float* r = t + i * ld;
    const int32_t ii = static_cast<int32_t>(i);
    for (int64_t j = 0; j < cols; ++j) {
      const bool g = r[j] > bv[j];
      bv[j] = g ? r[j] : bv[j];
      bi[j] = g ? ii : bi[j];
    }
  }
}

// bf16 path: row and column maxima fused into the product, block by block, then merged across
// blocks in index order (same tie rule as the float path). The similarity matrix is never stored.
struct BlockPartials {
  int64_t mblocks, nblocks;
  bool need_second;
  std::vector<RowBest> rows;                 // [row][column block]
  std::vector<std::pair<float, int32_t>> cols;  // [column][row block]
};

void visit_block(void* ctx, int64_t bm, int64_t bn, int64_t m0, int64_t n0, int64_t rows, int64_t cols,
                 const float* tile, int64_t ld) {
  auto& p = *static_cast<BlockPartials*>(ctx);
  for (int64_t r = 0; r < rows; ++r) {
    RowBest rb = row_best(tile + r * ld, cols, p.need_second);
    rb.index += n0;
    p.rows[static_cast<size_t>((m0 + r) * p.nblocks + bn)] = rb;
  }
  float bv[kBf16BlockCols];
  int32_t bi[kBf16BlockCols];
  column_best(tile, ld, rows, cols, bv, bi);
  for (int64_t c = 0; c < cols; ++c)
    p.cols[static_cast<size_t>((n0 + c) * p.mblocks + bm)] = {bv[c], static_cast<int32_t>(m0 + bi[c])};
}

void reduce_bf16_blocks(const Tensor& d0, const Tensor& d1, bool need_second, std::vector<int32_t>& best0,
                        std::vector<float>& s0, std::vector<float>& second0, std::vector<int32_t>& best1) {
  const int64_t N = d0.dim(0), M = d1.dim(0), D = d0.dim(1);
  BlockPartials p{(N + kBf16BlockRows - 1) / kBf16BlockRows, (M + kBf16BlockCols - 1) / kBf16BlockCols, need_second, {}, {}};
  p.rows.resize(static_cast<size_t>(N * p.nblocks));
  p.cols.resize(static_cast<size_t>(M * p.mblocks));
  gemm_bf16_nt_blocks(N, M, D, d0.data(), D, d1.data(), D, visit_block, &p);
  const float ninf = -std::numeric_limits<float>::infinity();
  for (int64_t i = 0; i < N; ++i) {
    float b = ninf, sec = ninf;
    int64_t idx = 0;
    for (int64_t k = 0; k < p.nblocks; ++k) {
      const RowBest& rb = p.rows[static_cast<size_t>(i * p.nblocks + k)];
      if (rb.best > b) {
        sec = std::max(sec, b);
        b = rb.best;
        idx = rb.index;
      } else {
        sec = std::max(sec, rb.best);
      }
      sec = std::max(sec, rb.second);
    }
    best0[static_cast<size_t>(i)] = static_cast<int32_t>(idx);
    s0[static_cast<size_t>(i)] = b;
    second0[static_cast<size_t>(i)] = sec;
  }
  for (int64_t j = 0; j < M; ++j) {
    float b = ninf;
    int32_t idx = 0;
    for (int64_t k = 0; k < p.mblocks; ++k) {
      const auto& c = p.cols[static_cast<size_t>(j * p.mblocks + k)];
      if (c.first > b) {
        b = c.first;
        idx = c.second;
      }
    }
    best1[static_cast<size_t>(j)] = idx;
  }
}

}  // namespace

Matches match_mnn(const Tensor& desc0, const Tensor& desc1, const MatchOptions& o) {
  o.check();
  check_ndim("match_mnn", "desc0", desc0, 2);
  check_ndim("match_mnn", "desc1", desc1, 2);
  if (desc0.dim(1) != desc1.dim(1))
    fail("match_mnn", "descriptor sizes differ: desc0 ", shape_str(desc0.shape()), ", desc1 ", shape_str(desc1.shape()));
  const int64_t N = desc0.dim(0), M = desc1.dim(0), D = desc0.dim(1);
  Matches out;
  if (N == 0 || M == 0) return out;
  std::vector<int32_t> best0(static_cast<size_t>(N)), best1(static_cast<size_t>(M));
  std::vector<float> s0(static_cast<size_t>(N)), second0(static_cast<size_t>(N));
  const bool need_second = o.ratio > 0;
  if (o.bf16) {
    reduce_bf16_blocks(desc0, desc1, need_second, best0, s0, second0, best1);
  } else {
    Tensor sim = Tensor::empty({N, M});
    gemm(Trans::kNo, Trans::kYes, N, M, D, 1.f, desc0.data(), D, desc1.data(), D, 0.f, sim.data(), M);
    // Branch-free loops so they vectorise; ties resolve to the lowest index in both directions.
    parallel_for(0, N, 64, [&](int64_t a, int64_t b) {
      for (int64_t i = a; i < b; ++i) {
        const RowBest rb = row_best(sim.data() + i * M, M, need_second);
        best0[static_cast<size_t>(i)] = static_cast<int32_t>(rb.index);
        s0[static_cast<size_t>(i)] = rb.best;
        second0[static_cast<size_t>(i)] = rb.second;
      }
    });
    parallel_for(0, M, 256, [&](int64_t a, int64_t b) {
      std::vector<float> bv(static_cast<size_t>(b - a));
      std::vector<int32_t> bi(static_cast<size_t>(b - a));
      column_best(sim.data() + a, M, N, b - a, bv.data(), bi.data());
      std::copy(bi.begin(), bi.end(), best1.begin() + a);
    });
  }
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
