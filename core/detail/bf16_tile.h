#pragma once
// Internal to the bf16 kernels (gemm_packed_bf16.cc, conv3x3_bf16.cc): the 8 x 48 VDPBF16PS
// register tile, its output stage, and the pair interleave of the packings. AVX512_BF16 only.
#include <immintrin.h>

#include <algorithm>
#include <cstdint>

namespace evn::detail {

inline __mmask16 mask_n(int64_t n) {
  return n >= 16 ? static_cast<__mmask16>(0xffff) : static_cast<__mmask16>((1u << std::max<int64_t>(n, 0)) - 1u);
}

// Two rows (k even, k + 1) of 16 columns as 16 pair words: word j = bf16(lo[j]) | bf16(hi[j]) << 16.
inline __m512i interleave_pairs(__m512 lo, __m512 hi) {
  const __m512i packed = (__m512i)_mm512_cvtne2ps_pbh(hi, lo);  // [lo0..lo15, hi0..hi15], nearest even
  const __m512i idx = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6,
                                       21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  return _mm512_permutexvar_epi16(idx, packed);
}

struct Tile8x48 {
  __m512 acc[8][3];
  Tile8x48() {
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r)
#pragma GCC unroll 3
      for (int v = 0; v < 3; ++v) acc[r][v] = _mm512_setzero_ps();
  }
  // acc[r] += a[r] (one pair word, broadcast) . b[0..48) (48 pair words), for the 8 rows.
  inline void step(const uint32_t* a, const uint32_t* b) {
    const __m512bh b0 = (__m512bh)_mm512_loadu_si512(b), b1 = (__m512bh)_mm512_loadu_si512(b + 16),
                   b2 = (__m512bh)_mm512_loadu_si512(b + 32);
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r) {
      const __m512bh ar = (__m512bh)_mm512_set1_epi32(static_cast<int>(a[r]));
      acc[r][0] = _mm512_dpbf16_ps(acc[r][0], ar, b0);
      acc[r][1] = _mm512_dpbf16_ps(acc[r][1], ar, b1);
      acc[r][2] = _mm512_dpbf16_ps(acc[r][2], ar, b2);
    }
  }
  // c[r][0..cols) = acc (+ bias[r]) (+ c when accumulate), clamped at 0 with relu; rows < `rows`.
  inline void store(float* c, int64_t ldc, int64_t rows, int64_t cols, const float* bias, bool accumulate,
                    bool relu) const {
    __mmask16 mask[3];
    for (int v = 0; v < 3; ++v) mask[v] = mask_n(cols - 16 * v);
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
};

}  // namespace evn::detail
