#include "core/gemm_bf16.h"

#include <algorithm>
#include <cstring>
#include <vector>

#include "core/gemm.h"
#include "core/parallel.h"

#if defined(__AVX512BF16__)
#include "core/detail/bf16_tile.h"
#endif

namespace evn {

#if defined(__AVX512BF16__)

bool bf16_gemm_available() { return true; }

namespace {
constexpr int64_t kMR = 8, kNR = 48;

// Rounds a row of K floats (K padded to even with a zero) to bf16 pairs: one uint32 per pair.
void row_to_pairs(const float* src, int64_t K, uint32_t* pairs) {
  const int64_t K2 = (K + 1) / 2;
  int64_t q = 0;
  for (; 2 * q + 32 <= K; q += 16) {
    const __m512 lo = _mm512_loadu_ps(src + 2 * q), hi = _mm512_loadu_ps(src + 2 * q + 16);
    // cvtne2ps(hi, lo) puts lo's 16 values in the low half: consecutive bf16 = consecutive pairs.
    _mm512_storeu_si512(pairs + q, (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
  }
  for (; q < K2; ++q) {
    const float a = src[2 * q], b = 2 * q + 1 < K ? src[2 * q + 1] : 0.f;
    __m512 v = _mm512_setzero_ps();
    v = _mm512_mask_mov_ps(v, 1, _mm512_set1_ps(a));
    v = _mm512_mask_mov_ps(v, 2, _mm512_set1_ps(b));
    alignas(64) uint16_t t[32];
    _mm512_store_si512(t, (__m512i)_mm512_cvtne2ps_pbh(_mm512_setzero_ps(), v));
    pairs[q] = static_cast<uint32_t>(t[0]) | (static_cast<uint32_t>(t[1]) << 16);
  }
}

// Packs rows [r0, r0 + rows) of X [.,K] into a panel of `width` rows: P[q][r] (uint32 pairs).
void pack_panel(const float* X, int64_t ld, int64_t r0, int64_t rows, int64_t width, int64_t K, uint32_t* P,
                std::vector<uint32_t>& tmp) {
  const int64_t K2 = (K + 1) / 2;
  tmp.resize(static_cast<size_t>(K2));
  for (int64_t r = 0; r < width; ++r) {
    if (r < rows) row_to_pairs(X + (r0 + r) * ld, K, tmp.data());
    for (int64_t q = 0; q < K2; ++q) P[q * width + r] = r < rows ? tmp[static_cast<size_t>(q)] : 0u;
  }
}

// The 8 x 48 tile of core/detail/bf16_tile.h (the training kernels' tile), stored without bias.
inline void kernel(int64_t K2, const uint32_t* a, const uint32_t* b, float* c, int64_t ldc, int64_t rows,
                   int64_t cols) {
  detail::Tile8x48 t;
  for (int64_t q = 0; q < K2; ++q, a += kMR, b += kNR) t.step(a, b);
  t.store(c, ldc, rows, cols, nullptr, false, false);
}
}  // namespace

namespace {
struct Packed {
  int64_t K2, mp, np;
  std::vector<uint32_t> a, b;
};
Packed pack_both(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb) {
  Packed p{(K + 1) / 2, (M + kMR - 1) / kMR, (N + kNR - 1) / kNR, {}, {}};
  p.a.resize(static_cast<size_t>(p.mp * kMR * p.K2));
  p.b.resize(static_cast<size_t>(p.np * kNR * p.K2));
  parallel_for(0, p.mp, 16, [&](int64_t a, int64_t e) {
    std::vector<uint32_t> tmp;
    for (int64_t q = a; q < e; ++q)
      pack_panel(A, lda, q * kMR, std::min(kMR, M - q * kMR), kMR, K, p.a.data() + q * kMR * p.K2, tmp);
  });
  parallel_for(0, p.np, 4, [&](int64_t a, int64_t e) {
    std::vector<uint32_t> tmp;
    for (int64_t q = a; q < e; ++q)
      pack_panel(B, ldb, q * kNR, std::min(kNR, N - q * kNR), kNR, K, p.b.data() + q * kNR * p.K2, tmp);
  });
  return p;
}
// One block: rows [m0, m0 + rows), cols [n0, n0 + cols) into c (ldc).
void block(const Packed& p, int64_t M, int64_t N, int64_t m0, int64_t n0, int64_t rows, int64_t cols, float* c,
           int64_t ldc) {
  for (int64_t pn = n0 / kNR; pn * kNR < n0 + cols; ++pn)
    for (int64_t pm = m0 / kMR; pm * kMR < m0 + rows; ++pm)
      kernel(p.K2, p.a.data() + pm * kMR * p.K2, p.b.data() + pn * kNR * p.K2, c + (pm * kMR - m0) * ldc + (pn * kNR - n0),
             ldc, std::min(kMR, M - pm * kMR), std::min(kNR, N - pn * kNR));
}
static_assert(kBf16BlockRows % kMR == 0 && kBf16BlockCols % kNR == 0);
}  // namespace

void gemm_bf16_nt(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                  float* C, int64_t ldc) {
  if (M <= 0 || N <= 0) return;
  const Packed p = pack_both(M, N, K, A, lda, B, ldb);
  const int64_t mblocks = (M + kBf16BlockRows - 1) / kBf16BlockRows, nblocks = (N + kBf16BlockCols - 1) / kBf16BlockCols;
  parallel_for(0, mblocks * nblocks, 1, [&](int64_t i0, int64_t i1) {
    for (int64_t it = i0; it < i1; ++it) {
      const int64_t m0 = (it % mblocks) * kBf16BlockRows, n0 = (it / mblocks) * kBf16BlockCols;
      block(p, M, N, m0, n0, std::min(kBf16BlockRows, M - m0), std::min(kBf16BlockCols, N - n0), C + m0 * ldc + n0, ldc);
    }
  });
}

void gemm_bf16_nt_blocks(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                         Bf16BlockVisitor visit, void* ctx) {
  if (M <= 0 || N <= 0) return;
  const Packed p = pack_both(M, N, K, A, lda, B, ldb);
  const int64_t mblocks = (M + kBf16BlockRows - 1) / kBf16BlockRows, nblocks = (N + kBf16BlockCols - 1) / kBf16BlockCols;
  parallel_for(0, mblocks * nblocks, 1, [&](int64_t i0, int64_t i1) {
    thread_local std::vector<float> tile;
    tile.resize(static_cast<size_t>(kBf16BlockRows * kBf16BlockCols));
    for (int64_t it = i0; it < i1; ++it) {
      const int64_t bm = it % mblocks, bn = it / mblocks, m0 = bm * kBf16BlockRows, n0 = bn * kBf16BlockCols;
      const int64_t rows = std::min(kBf16BlockRows, M - m0), cols = std::min(kBf16BlockCols, N - n0);
      block(p, M, N, m0, n0, rows, cols, tile.data(), kBf16BlockCols);
      visit(ctx, bm, bn, m0, n0, rows, cols, tile.data(), kBf16BlockCols);
    }
  });
}

#else

bool bf16_gemm_available() { return false; }

void gemm_bf16_nt(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                  float* C, int64_t ldc) {
  gemm(Trans::kNo, Trans::kYes, M, N, K, 1.f, A, lda, B, ldb, 0.f, C, ldc);
}

void gemm_bf16_nt_blocks(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                         Bf16BlockVisitor visit, void* ctx) {
  // Portable build: the full float product, then the same block grid over it.
  if (M <= 0 || N <= 0) return;
  std::vector<float> C(static_cast<size_t>(M * N));
  gemm(Trans::kNo, Trans::kYes, M, N, K, 1.f, A, lda, B, ldb, 0.f, C.data(), N);
  for (int64_t m0 = 0, bm = 0; m0 < M; m0 += kBf16BlockRows, ++bm)
    for (int64_t n0 = 0, bn = 0; n0 < N; n0 += kBf16BlockCols, ++bn)
      visit(ctx, bm, bn, m0, n0, std::min(kBf16BlockRows, M - m0), std::min(kBf16BlockCols, N - n0),
            C.data() + m0 * N + n0, N);
}

#endif

}  // namespace evn
