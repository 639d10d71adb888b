#include "core/gemm_packed.h"

#include <algorithm>
#include <cstring>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace evn {

void pack_a(Trans ta, int64_t M, int64_t K, const float* A, int64_t lda, float* Ap) {
  for (int64_t i0 = 0; i0 < M; i0 += kPackMR) {
    float* dst = Ap + i0 * K;
    const int64_t rows = std::min(kPackMR, M - i0);
    for (int64_t k = 0; k < K; ++k) {
      float* d = dst + k * kPackMR;
      for (int64_t r = 0; r < rows; ++r)
        d[r] = ta == Trans::kNo ? A[(i0 + r) * lda + k] : A[k * lda + i0 + r];
      for (int64_t r = rows; r < kPackMR; ++r) d[r] = 0.f;
    }
  }
}

void pack_b(Trans tb, int64_t K, int64_t N, const float* B, int64_t ldb, float* Bp) {
  for (int64_t j0 = 0; j0 < N; j0 += kPackNR) {
    float* dst = Bp + j0 * K;
    const int64_t cols = std::min(kPackNR, N - j0);
    if (tb == Trans::kNo) {
      for (int64_t k = 0; k < K; ++k) {
        float* d = dst + k * kPackNR;
        std::memcpy(d, B + k * ldb + j0, static_cast<size_t>(cols) * sizeof(float));
        for (int64_t j = cols; j < kPackNR; ++j) d[j] = 0.f;
      }
    } else {
      for (int64_t j = 0; j < kPackNR; ++j) {
        if (j < cols) {
          const float* src = B + (j0 + j) * ldb;
          for (int64_t k = 0; k < K; ++k) dst[k * kPackNR + j] = src[k];
        } else {
          for (int64_t k = 0; k < K; ++k) dst[k * kPackNR + j] = 0.f;
        }
      }
    }
  }
}

#if defined(__AVX512F__)

bool packed_gemm_available() { return true; }

namespace {

// acc[r][v] (8 rows x 3 vectors of 16) over the whole K, then one store pass: rows < `rows`,
// columns < `cols` (masked), optionally adding C and bias.
inline void kernel_8x48(int64_t K, const float* a, const float* b, float* c, int64_t ldc, int64_t rows,
                        int64_t cols, const float* bias, bool accumulate, bool relu) {
  __m512 acc[8][3];
#pragma GCC unroll 8
  for (int r = 0; r < 8; ++r)
#pragma GCC unroll 3
    for (int v = 0; v < 3; ++v) acc[r][v] = _mm512_setzero_ps();
  for (int64_t k = 0; k < K; ++k) {
    const __m512 b0 = _mm512_loadu_ps(b), b1 = _mm512_loadu_ps(b + 16), b2 = _mm512_loadu_ps(b + 32);
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r) {
      const __m512 ar = _mm512_set1_ps(a[r]);
      acc[r][0] = _mm512_fmadd_ps(ar, b0, acc[r][0]);
      acc[r][1] = _mm512_fmadd_ps(ar, b1, acc[r][1]);
      acc[r][2] = _mm512_fmadd_ps(ar, b2, acc[r][2]);
    }
    a += 8;
    b += 48;
  }
  __mmask16 mask[3];
  for (int v = 0; v < 3; ++v) {
    const int64_t n = std::clamp<int64_t>(cols - 16 * v, 0, 16);
    mask[v] = static_cast<__mmask16>((1u << n) - 1u);
  }
#pragma GCC unroll 8
  for (int r = 0; r < 8; ++r) {
    if (r >= rows) break;
    float* cr = c + r * ldc;
    const __m512 bv = _mm512_set1_ps(bias ? bias[r] : 0.f);
#pragma GCC unroll 3
    for (int v = 0; v < 3; ++v) {
      __m512 x = _mm512_add_ps(acc[r][v], bv);
      if (accumulate) x = _mm512_add_ps(x, _mm512_maskz_loadu_ps(mask[v], cr + 16 * v));
      if (relu) x = _mm512_max_ps(x, _mm512_setzero_ps());
      _mm512_mask_storeu_ps(cr + 16 * v, mask[v], x);
    }
  }
}

}  // namespace

void gemm_packed(int64_t M, int64_t N, int64_t K, const float* Ap, const float* Bp, float* C,
                 int64_t ldc, const float* bias, bool accumulate, bool relu) {
  // B panel outer: one 48-column panel (K x 48) stays hot in L1/L2 across all A panels.
  for (int64_t j0 = 0; j0 < N; j0 += kPackNR) {
    const float* bp = Bp + j0 * K;
    for (int64_t i0 = 0; i0 < M; i0 += kPackMR)
      kernel_8x48(K, Ap + i0 * K, bp, C + i0 * ldc + j0, ldc, std::min(kPackMR, M - i0),
                  std::min(kPackNR, N - j0), bias ? bias + i0 : nullptr, accumulate, relu);
  }
}

#else

bool packed_gemm_available() { return false; }

void gemm_packed(int64_t M, int64_t N, int64_t K, const float* Ap, const float* Bp, float* C,
                 int64_t ldc, const float* bias, bool accumulate, bool relu) {
  // Portable build: same packed layout, scalar loops (used only if a caller skips the check).
  for (int64_t i = 0; i < M; ++i)
    for (int64_t j = 0; j < N; ++j) {
      float s = 0;
      const float* a = Ap + (i / kPackMR) * kPackMR * K + i % kPackMR;
      const float* b = Bp + (j / kPackNR) * kPackNR * K + j % kPackNR;
      for (int64_t k = 0; k < K; ++k) s += a[k * kPackMR] * b[k * kPackNR];
      float& c = C[i * ldc + j];
      c = (accumulate ? c : 0.f) + s + (bias ? bias[i] : 0.f);
      if (relu) c = std::max(c, 0.f);
    }
}

#endif

}  // namespace evn
