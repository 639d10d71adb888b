#pragma once
// Internal to the bf16 kernels (gemm_packed_bf16.cc, conv3x3_bf16.cc): the 8 x 48 VDPBF16PS
// register tile (and its 8 x 32 sibling), their output stage, and the pair interleave and transposes of the packings.
// AVX512_BF16 only.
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

// 16 consecutive pairs of a contiguous row: src[2q], src[2q + 1] for q < 16, n valid floats (<= 32).
inline __m512i row_pairs(const float* src, int64_t n) {
  const __m512 lo = _mm512_maskz_loadu_ps(mask_n(n), src), hi = _mm512_maskz_loadu_ps(mask_n(n - 16), src + 16);
  // cvtne2ps(hi, lo) puts lo's 16 values in the low half: consecutive bf16 = consecutive pairs.
  return (__m512i)_mm512_cvtne2ps_pbh(hi, lo);
}

// The same from a row of bf16 bits: the pairs are its 32-bit words as they lie.
inline __m512i row_pairs(const uint16_t* src, int64_t n) {
  const __mmask32 m = n >= 32 ? ~__mmask32{0} : static_cast<__mmask32>((uint64_t{1} << std::max<int64_t>(n, 0)) - 1u);
  return _mm512_maskz_loadu_epi16(m, src);
}

// r[i] = row i of a 16 x 16 block of 32-bit words; on return r[i] = column i.
inline void transpose16(__m512i r[16]) {
  __m512i t[16];
  for (int i = 0; i < 8; ++i) {
    t[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
  }
  for (int i = 0; i < 4; ++i) {  // r[4i + e]: rows 4i..4i+3 of column 4L + e in 128-bit lane L
    r[4 * i + 0] = _mm512_unpacklo_epi64(t[4 * i], t[4 * i + 2]);
    r[4 * i + 1] = _mm512_unpackhi_epi64(t[4 * i], t[4 * i + 2]);
    r[4 * i + 2] = _mm512_unpacklo_epi64(t[4 * i + 1], t[4 * i + 3]);
    r[4 * i + 3] = _mm512_unpackhi_epi64(t[4 * i + 1], t[4 * i + 3]);
  }
  __m512i o[16];
  for (int e = 0; e < 4; ++e) {  // column 4L + e gathers lane L of r[e], r[4 + e], r[8 + e], r[12 + e]
    const __m512i a = _mm512_shuffle_i32x4(r[e], r[4 + e], 0x88), b = _mm512_shuffle_i32x4(r[e], r[4 + e], 0xDD);
    const __m512i c = _mm512_shuffle_i32x4(r[8 + e], r[12 + e], 0x88), d = _mm512_shuffle_i32x4(r[8 + e], r[12 + e], 0xDD);
    o[e] = _mm512_shuffle_i32x4(a, c, 0x88);
    o[8 + e] = _mm512_shuffle_i32x4(a, c, 0xDD);
    o[4 + e] = _mm512_shuffle_i32x4(b, d, 0x88);
    o[12 + e] = _mm512_shuffle_i32x4(b, d, 0xDD);
  }
  for (int i = 0; i < 16; ++i) r[i] = o[i];
}

// r[0..8) = 8 rows of 16 words; on return r[k] = columns 2k and 2k + 1 (8 words each): the
// transposed 16 x 8 block as 8 consecutive vectors. Half the shuffles of transpose16 on 8 live rows.
inline void transpose8x16(__m512i r[8]) {
  __m512i t[8], a[4], b[4];
  for (int i = 0; i < 4; ++i) {
    t[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
  }
  // a[e] (rows 0-3) and b[e] (rows 4-7): column 4L + e in 128-bit lane L.
  a[0] = _mm512_unpacklo_epi64(t[0], t[2]), a[1] = _mm512_unpackhi_epi64(t[0], t[2]);
  a[2] = _mm512_unpacklo_epi64(t[1], t[3]), a[3] = _mm512_unpackhi_epi64(t[1], t[3]);
  b[0] = _mm512_unpacklo_epi64(t[4], t[6]), b[1] = _mm512_unpackhi_epi64(t[4], t[6]);
  b[2] = _mm512_unpacklo_epi64(t[5], t[7]), b[3] = _mm512_unpackhi_epi64(t[5], t[7]);
  for (int e = 0; e < 4; e += 2) {
    // u = [a_e L0, a_e L1, b_e L0, b_e L1], v the same for lanes 2 and 3; then column 4L + e and
    // 4L + e + 1 side by side: [a_e L, b_e L, a_e+1 L, b_e+1 L].
    const __m512i u0 = _mm512_shuffle_i32x4(a[e], b[e], 0x44), v0 = _mm512_shuffle_i32x4(a[e], b[e], 0xEE);
    const __m512i u1 = _mm512_shuffle_i32x4(a[e + 1], b[e + 1], 0x44), v1 = _mm512_shuffle_i32x4(a[e + 1], b[e + 1], 0xEE);
    r[0 + e / 2] = _mm512_shuffle_i32x4(u0, u1, 0x88);
    r[2 + e / 2] = _mm512_shuffle_i32x4(u0, u1, 0xDD);
    r[4 + e / 2] = _mm512_shuffle_i32x4(v0, v1, 0x88);
    r[6 + e / 2] = _mm512_shuffle_i32x4(v0, v1, 0xDD);
  }
}

// Pairs q in [0, K2) of `rows` contiguous rows (row r at X + r * ld, K floats) written transposed:
// P[q * width + r], for a group of min(16, width) lanes; lanes from `rows` to the group's end are zero.
template <class T>  // float, or uint16_t (bf16 bits)
inline void pack_rows_transposed(const T* X, int64_t ld, int64_t rows, int64_t K, uint32_t* P, int64_t width) {
  const int64_t K2 = (K + 1) / 2;
  if (width == 8) {  // 8-lane panels (the A side): 16 pairs of 8 rows are 128 consecutive words
    for (int64_t q0 = 0; q0 < K2; q0 += 16) {
      __m512i r[8];
      for (int i = 0; i < 8; ++i) r[i] = i < rows ? row_pairs(X + i * ld + 2 * q0, K - 2 * q0) : _mm512_setzero_si512();
      transpose8x16(r);
      const int64_t nq = std::min<int64_t>(16, K2 - q0);
      for (int64_t k = 0; 2 * k < nq; ++k) {
        if (2 * k + 1 < nq) _mm512_storeu_si512(P + (q0 + 2 * k) * 8, r[k]);
        else _mm512_mask_storeu_epi32(P + (q0 + 2 * k) * 8, 0x00ff, r[k]);  // the last odd pair
      }
    }
    return;
  }
  for (int64_t q0 = 0; q0 < K2; q0 += 16) {
    __m512i r[16];
    for (int i = 0; i < 16; ++i)
      r[i] = i < rows ? row_pairs(X + i * ld + 2 * q0, K - 2 * q0) : _mm512_setzero_si512();
    transpose16(r);
    const int64_t nq = std::min<int64_t>(16, K2 - q0);
    const __mmask16 m = mask_n(rows), pad = static_cast<__mmask16>(mask_n(std::min<int64_t>(16, width)) & ~m);
    for (int64_t i = 0; i < nq; ++i) _mm512_mask_storeu_epi32(P + (q0 + i) * width, m, r[i]);
    if (pad)  // zero the panel's padding lanes of this group
      for (int64_t i = 0; i < nq; ++i) _mm512_mask_storeu_epi32(P + (q0 + i) * width, pad, _mm512_setzero_si512());
  }
}

// 8 rows x NV vectors of 16 fp32 accumulators (NV = 3: the 8 x 48 tile of the GEMMs; NV = 2 for
// the direct convolution on rows of 32 or 64 pixels, where 48-wide chunks would compute a third
// of their columns for nothing).
template <int NV>
struct Tile8xN {
  static_assert(NV >= 1 && NV <= 3, "8 x 16 NV accumulators must leave registers for the operands");
  __m512 acc[8][NV];
  Tile8xN() {
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r)
#pragma GCC unroll 3
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_setzero_ps();
  }
  // acc[r] += a[r] (one pair word, broadcast) . b[0..16 NV) (pair words), for the 8 rows.
  inline void step(const uint32_t* a, const uint32_t* b) {
    if constexpr (NV == 3) step(a, b, b + 16, b + 32);
    else {
      __m512bh bv[NV];
#pragma GCC unroll 3
      for (int v = 0; v < NV; ++v) bv[v] = (__m512bh)_mm512_loadu_si512(b + 16 * v);
#pragma GCC unroll 8
      for (int r = 0; r < 8; ++r) {
        const __m512bh ar = (__m512bh)_mm512_set1_epi32(static_cast<int>(a[r]));
#pragma GCC unroll 3
        for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_dpbf16_ps(acc[r][v], ar, bv[v]);
      }
    }
  }
  // One vector of b already loaded (NV = 1): tiles that share it (more rows) load it once.
  inline void step_loaded(const uint32_t* a, __m512bh bv) {
    static_assert(NV == 1, "one loaded vector");
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r) acc[r][0] = _mm512_dpbf16_ps(acc[r][0], (__m512bh)_mm512_set1_epi32(static_cast<int>(a[r])), bv);
  }
  // The same with the three 16-word vectors of b at their own addresses (NV = 3).
  inline void step(const uint32_t* a, const uint32_t* p0, const uint32_t* p1, const uint32_t* p2) {
    static_assert(NV == 3, "three addresses for three vectors");
    const __m512bh b0 = (__m512bh)_mm512_loadu_si512(p0), b1 = (__m512bh)_mm512_loadu_si512(p1),
                   b2 = (__m512bh)_mm512_loadu_si512(p2);
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r) {
      const __m512bh ar = (__m512bh)_mm512_set1_epi32(static_cast<int>(a[r]));
      acc[r][0] = _mm512_dpbf16_ps(acc[r][0], ar, b0);
      acc[r][1] = _mm512_dpbf16_ps(acc[r][1], ar, b1);
      acc[r][2] = _mm512_dpbf16_ps(acc[r][2], ar, b2);
    }
  }
  // c[r][0..cols) = acc (+ bias[r]) (+ c when accumulate), clamped at 0 with relu; rows < `rows`.
  // Then, with scale or shift, fma(v, scale[r], shift[r]) (an eval-mode BatchNorm after the ReLU,
  // in the registers instead of a second pass over the stored tile; a missing one is 1 or 0).
  inline void store(float* c, int64_t ldc, int64_t rows, int64_t cols, const float* bias, bool accumulate,
                    bool relu, const float* scale = nullptr, const float* shift = nullptr) const {
    const bool affine = scale || shift;
    __mmask16 mask[NV];
    for (int v = 0; v < NV; ++v) mask[v] = mask_n(cols - 16 * v);
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r) {
      if (r >= rows) break;
      float* cr = c + r * ldc;
      const __m512 bv = _mm512_set1_ps(bias ? bias[r] : 0.f);
#pragma GCC unroll 3
      for (int v = 0; v < NV; ++v) {
        __m512 x = _mm512_add_ps(acc[r][v], bv);
        if (accumulate) x = _mm512_add_ps(x, _mm512_maskz_loadu_ps(mask[v], cr + 16 * v));
        if (relu) x = _mm512_max_ps(x, _mm512_setzero_ps());
        if (affine) x = _mm512_fmadd_ps(x, _mm512_set1_ps(scale ? scale[r] : 1.f), _mm512_set1_ps(shift ? shift[r] : 0.f));
        _mm512_mask_storeu_ps(cr + 16 * v, mask[v], x);
      }
    }
  }
  // Training's forward epilogue: v = acc (+ bias[r]), clamped at 0 with relu, stored as bf16 bits
  // (round to nearest even, as floats_to_bf16) at c[r][0..cols); st[2 r], st[2 r + 1] = the sum and
  // the sum of squares of the fp32 v over the cols (BatchNorm's statistics from the registers),
  // unless st is null.
  inline void store_bf16_stats(uint16_t* c, int64_t ldc, int64_t rows, int64_t cols, const float* bias, bool relu,
                               float* st) const {
    __mmask16 mask[NV];
    for (int v = 0; v < NV; ++v) mask[v] = mask_n(cols - 16 * v);
#pragma GCC unroll 8
    for (int r = 0; r < 8; ++r) {
      if (r >= rows) break;
      uint16_t* cr = c + r * ldc;
      const __m512 bv = _mm512_set1_ps(bias ? bias[r] : 0.f);
      __m512 sum = _mm512_setzero_ps(), sq = _mm512_setzero_ps();
#pragma GCC unroll 3
      for (int v = 0; v < NV; ++v) {
        __m512 x = _mm512_maskz_add_ps(mask[v], acc[r][v], bv);  // lanes past cols: 0, out of the sums
        if (relu) x = _mm512_max_ps(x, _mm512_setzero_ps());
        _mm256_mask_storeu_epi16(cr + 16 * v, mask[v], (__m256i)_mm512_cvtneps_pbh(x));
        sum = _mm512_add_ps(sum, x);
        sq = _mm512_fmadd_ps(x, x, sq);
      }
      if (st) {
        st[2 * r] = _mm512_reduce_add_ps(sum);
        st[2 * r + 1] = _mm512_reduce_add_ps(sq);
      }
    }
  }
};
using Tile8x48 = Tile8xN<3>;

}  // namespace evn::detail
