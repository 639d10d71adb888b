#include "core/gemm_packed_bf16.h"

#include <algorithm>
#include <cstring>
#include <vector>

#include "core/error.h"

#if defined(__AVX512BF16__)
#include <immintrin.h>

#include "core/detail/bf16_tile.h"
#endif

namespace evn {

namespace {
inline uint32_t pair_scalar(float lo, float hi) {
  return static_cast<uint32_t>(float_to_bf16(lo)) | (static_cast<uint32_t>(float_to_bf16(hi)) << 16);
}
}  // namespace

void floats_to_bf16(const float* x, int64_t n, uint16_t* out) {
  int64_t i = 0;
#if defined(__AVX512BF16__)
  for (; i + 16 <= n; i += 16)
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + i), (__m256i)_mm512_cvtneps_pbh(_mm512_loadu_ps(x + i)));
#endif
  for (; i < n; ++i) out[i] = float_to_bf16(x[i]);
}

#if defined(__AVX512BF16__)

bool bf16_packed_available() { return true; }

namespace {

using detail::interleave_pairs;
using detail::mask_n;

using detail::pack_rows_transposed;
using detail::row_pairs;
using detail::transpose16;

}  // namespace

void pack_a_bf16(Trans ta, int64_t M, int64_t K, const float* A, int64_t lda, uint32_t* Ap) {
  const int64_t K2 = (K + 1) / 2;
  for (int64_t i0 = 0; i0 < M; i0 += kPackMR) {
    uint32_t* dst = Ap + i0 * K2;
    const int64_t rows = std::min(kPackMR, M - i0);
    if (ta == Trans::kNo) {
      // Each row's pairs are contiguous: 8 rows at a time through the transpose.
      pack_rows_transposed(A + i0 * lda, lda, rows, K, dst, kPackMR);
    } else {
      for (int64_t q = 0; q < K2; ++q)
        for (int64_t r = 0; r < kPackMR; ++r)
          dst[q * kPackMR + r] = r < rows ? pair_scalar(A[2 * q * lda + i0 + r], 2 * q + 1 < K ? A[(2 * q + 1) * lda + i0 + r] : 0.f) : 0u;
    }
  }
}

void pack_b_bf16(Trans tb, int64_t K, int64_t N, const float* B, int64_t ldb, uint32_t* Bp) {
  const int64_t K2 = (K + 1) / 2;
  for (int64_t j0 = 0; j0 < N; j0 += kPackNR) {
    uint32_t* dst = Bp + j0 * K2;
    const int64_t cols = std::min(kPackNR, N - j0);
    if (tb == Trans::kNo) {
      __mmask16 m[3];
      for (int v = 0; v < 3; ++v) m[v] = mask_n(cols - 16 * v);
      for (int64_t q = 0; q < K2; ++q) {
        const float* lo = B + 2 * q * ldb + j0;
        const float* hi = lo + ldb;
        const bool has_hi = 2 * q + 1 < K;
        for (int v = 0; v < 3; ++v) {
          const __m512 l = _mm512_maskz_loadu_ps(m[v], lo + 16 * v);
          const __m512 h = has_hi ? _mm512_maskz_loadu_ps(m[v], hi + 16 * v) : _mm512_setzero_ps();
          _mm512_storeu_si512(dst + q * kPackNR + 16 * v, interleave_pairs(l, h));
        }
      }
    } else {
      // Column j of op(B) is row j of B, contiguous in k: 16 rows at a time through a transpose.
      for (int64_t g = 0; g < kPackNR; g += 16)
        pack_rows_transposed(B + (j0 + g) * ldb, ldb, std::clamp<int64_t>(cols - g, 0, 16), K, dst + g, kPackNR);
    }
  }
}

void pack_b_bf16_im2col(const float* x, const ConvShape& s, int64_t p0, int64_t p1, uint32_t* Bp) {
  if (s.SH != 1 || s.SW != 1) fail("pack_b_bf16_im2col", "stride ", s.SH, "x", s.SW, " not supported (stride 1 only)");
  const int64_t K = s.K(), K2 = (K + 1) / 2, OW = s.OW(), ncols = p1 - p0, taps = s.KH * s.KW;
  // Row r of the im2col matrix reads x[c, oh - PH + kh, ow - PW + kw] with r = c * taps + tap: its
  // channel plane and tap. The odd-K pad row reads nothing (tap -1: always masked).
  thread_local std::vector<const float*> plane;
  thread_local std::vector<int32_t> tap;
  plane.resize(static_cast<size_t>(2 * K2));
  tap.resize(static_cast<size_t>(2 * K2));
  for (int64_t r = 0; r < 2 * K2; ++r) {
    plane[static_cast<size_t>(r)] = x + std::min(r, K - 1) / taps * s.H * s.W;
    tap[static_cast<size_t>(r)] = r < K ? static_cast<int32_t>(r % taps) : static_cast<int32_t>(taps);
  }
  // Per run of <= 16 pixels inside one output row and per tap: the offset of its first input pixel
  // in the channel plane and the mask of lanes inside the image (zero-padding lanes masked: their
  // addresses are never touched, AVX-512 masked loads suppress faults). Entry `taps` is all-masked.
  // Local arrays (not heap) so the inner loop keeps its tables in registers and L1.
  constexpr int kMaxRuns = 8, kMaxTaps = 49;
  if (taps > kMaxTaps) {  // kernels beyond 7x7: im2col, then pack (same words)
    std::vector<float> col(static_cast<size_t>(K * ncols));
    im2col(x, s, p0, p1, col.data(), ncols);
    return pack_b_bf16(Trans::kNo, K, ncols, col.data(), ncols, Bp);
  }
  int64_t off[kMaxRuns][kMaxTaps + 1] = {};
  __mmask16 msk[kMaxRuns][kMaxTaps + 1] = {};
  int64_t lane[kMaxRuns], len[kMaxRuns];
  uint32_t* dst = nullptr;
  int nruns = 0;
  const float* const* pl = plane.data();
  const int32_t* tp = tap.data();
  auto flush = [&] {
    for (int64_t q = 0; q < K2; ++q) {
      const float* a = pl[2 * q];
      const float* b = pl[2 * q + 1];
      const int32_t ta = tp[2 * q], tb = tp[2 * q + 1];
      uint32_t* d = dst + q * kPackNR;
      for (int i = 0; i < nruns; ++i) {
        const __m512 lo = _mm512_maskz_loadu_ps(msk[i][ta], reinterpret_cast<const float*>(reinterpret_cast<uintptr_t>(a) + off[i][ta] * 4));
        const __m512 hi = _mm512_maskz_loadu_ps(msk[i][tb], reinterpret_cast<const float*>(reinterpret_cast<uintptr_t>(b) + off[i][tb] * 4));
        const __m512i w = interleave_pairs(lo, hi);
        if (len[i] == 16) _mm512_storeu_si512(d + lane[i], w);
        else _mm512_mask_storeu_epi32(d + lane[i], mask_n(len[i]), w);
      }
    }
    nruns = 0;
  };
  for (int64_t j0 = 0; j0 < ncols; j0 += kPackNR) {
    dst = Bp + j0 * K2;
    const int64_t cols = std::min(kPackNR, ncols - j0);
    if (cols < kPackNR) std::memset(dst, 0, static_cast<size_t>(K2 * kPackNR) * sizeof(uint32_t));
    for (int64_t j = 0; j < cols;) {
      const int64_t p = p0 + j0 + j, oh = p / OW, ow = p % OW;
      const int64_t n = std::min({cols - j, OW - ow, int64_t{16}});
      for (int64_t t = 0; t < taps; ++t) {
        const int64_t ih = oh + t / s.KW - s.PH, iw = ow + t % s.KW - s.PW;
        const int64_t lo = std::max<int64_t>(0, -iw), hi = std::min<int64_t>(n, s.W - iw);
        const bool inside = ih >= 0 && ih < s.H && hi > lo;
        msk[nruns][t] = inside ? static_cast<__mmask16>(mask_n(hi) & ~mask_n(lo)) : static_cast<__mmask16>(0);
        off[nruns][t] = inside ? ih * s.W + iw : 0;
      }
      lane[nruns] = j;
      len[nruns++] = n;
      j += n;
      if (nruns == kMaxRuns) flush();  // narrow images split a panel into many runs
    }
    if (nruns) flush();
  }
}

namespace {

inline void kernel_8x48(int64_t K2, const uint32_t* a, const uint32_t* b, float* c, int64_t ldc, int64_t rows,
                        int64_t cols, const float* bias, bool accumulate, bool relu) {
  detail::Tile8x48 t;
  for (int64_t q = 0; q < K2; ++q, a += kPackMR, b += kPackNR) t.step(a, b);
  t.store(c, ldc, rows, cols, bias, accumulate, relu);
}

}  // namespace

void gemm_packed_bf16(int64_t M, int64_t N, int64_t K, const uint32_t* Ap, const uint32_t* Bp, float* C,
                      int64_t ldc, const float* bias, bool accumulate, bool relu) {
  const int64_t K2 = (K + 1) / 2;
  // B panel outer: one 48-column panel (K/2 x 48 words) stays hot across all A panels.
  for (int64_t j0 = 0; j0 < N; j0 += kPackNR) {
    const uint32_t* bp = Bp + j0 * K2;
    for (int64_t i0 = 0; i0 < M; i0 += kPackMR)
      kernel_8x48(K2, Ap + i0 * K2, bp, C + i0 * ldc + j0, ldc, std::min(kPackMR, M - i0),
                  std::min(kPackNR, N - j0), bias ? bias + i0 : nullptr, accumulate, relu);
  }
}

#else

bool bf16_packed_available() { return false; }

// Portable build: the same layouts and rounding in scalar code (callers fall back to fp32 first;
// these keep the functions defined and testable everywhere).
namespace {
// Element (i, k) of op(X) for X stored [rows, k] (kNo) or [k, rows] (kYes).
inline float at(Trans t, const float* X, int64_t ld, int64_t i, int64_t k) {
  return t == Trans::kNo ? X[i * ld + k] : X[k * ld + i];
}
}  // namespace

void pack_a_bf16(Trans ta, int64_t M, int64_t K, const float* A, int64_t lda, uint32_t* Ap) {
  const int64_t K2 = (K + 1) / 2;
  for (int64_t i0 = 0; i0 < M; i0 += kPackMR)
    for (int64_t q = 0; q < K2; ++q)
      for (int64_t r = 0; r < kPackMR; ++r) {
        const int64_t i = i0 + r;
        Ap[i0 * K2 + q * kPackMR + r] =
            i < M ? pair_scalar(at(ta, A, lda, i, 2 * q), 2 * q + 1 < K ? at(ta, A, lda, i, 2 * q + 1) : 0.f) : 0u;
      }
}

void pack_b_bf16(Trans tb, int64_t K, int64_t N, const float* B, int64_t ldb, uint32_t* Bp) {
  const int64_t K2 = (K + 1) / 2;
  const Trans tj = tb == Trans::kNo ? Trans::kYes : Trans::kNo;  // element (j, k) of op(B)^T
  for (int64_t j0 = 0; j0 < N; j0 += kPackNR)
    for (int64_t q = 0; q < K2; ++q)
      for (int64_t c = 0; c < kPackNR; ++c) {
        const int64_t j = j0 + c;
        Bp[j0 * K2 + q * kPackNR + c] =
            j < N ? pair_scalar(at(tj, B, ldb, j, 2 * q), 2 * q + 1 < K ? at(tj, B, ldb, j, 2 * q + 1) : 0.f) : 0u;
      }
}

void pack_b_bf16_im2col(const float* x, const ConvShape& s, int64_t p0, int64_t p1, uint32_t* Bp) {
  if (s.SH != 1 || s.SW != 1) fail("pack_b_bf16_im2col", "stride ", s.SH, "x", s.SW, " not supported (stride 1 only)");
  std::vector<float> col(static_cast<size_t>(s.K() * (p1 - p0)));
  im2col(x, s, p0, p1, col.data(), p1 - p0);
  pack_b_bf16(Trans::kNo, s.K(), p1 - p0, col.data(), p1 - p0, Bp);
}

void gemm_packed_bf16(int64_t M, int64_t N, int64_t K, const uint32_t* Ap, const uint32_t* Bp, float* C,
                      int64_t ldc, const float* bias, bool accumulate, bool relu) {
  const int64_t K2 = (K + 1) / 2;
  for (int64_t i = 0; i < M; ++i)
    for (int64_t j = 0; j < N; ++j) {
      float s = 0;
      const uint32_t* a = Ap + (i / kPackMR) * kPackMR * K2 + i % kPackMR;
      const uint32_t* b = Bp + (j / kPackNR) * kPackNR * K2 + j % kPackNR;
      for (int64_t q = 0; q < K2; ++q) {
        const uint32_t x = a[q * kPackMR], y = b[q * kPackNR];
        s += bf16_to_float(static_cast<uint16_t>(x)) * bf16_to_float(static_cast<uint16_t>(y));
        s += bf16_to_float(static_cast<uint16_t>(x >> 16)) * bf16_to_float(static_cast<uint16_t>(y >> 16));
      }
      float& c = C[i * ldc + j];
      c = (accumulate ? c : 0.f) + s + (bias ? bias[i] : 0.f);
      if (relu) c = std::max(c, 0.f);
    }
}

#endif

}  // namespace evn
