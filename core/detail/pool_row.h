#pragma once
// Internal: the 2x2 max-pool's rows (core/pool.h), forward and backward. pool_row: one output row from input rows r0, r1, windows
// [0, OW); with kAffine the pooled values are fma(r, scale, shift) (a BatchNorm output pooled
// without being stored). Strict > in window order keeps the first maximum; the vector body (16
// windows, AVX-512) compares the same way (ordered greater-than) and uses the same fused
// multiply-add, so both give the scalar loop's bits, NaN included.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <type_traits>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace evn::detail {

template <bool kAffine, class T>
inline void pool_row(const T* r0, const T* r1, int64_t OW, T* yp, uint8_t* ap, T scale = T(1), T shift = T(0)) {
  auto val = [&](T v) { return kAffine ? std::fma(v, scale, shift) : v; };
  int64_t ow = 0;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    const __m512i ev = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    const __m512i od = _mm512_add_epi32(ev, _mm512_set1_epi32(1));
    const __m512 sc = _mm512_set1_ps(scale), sh = _mm512_set1_ps(shift);
    auto load = [&](const float* p) {
      const __m512 v = _mm512_loadu_ps(p);
      return kAffine ? _mm512_fmadd_ps(v, sc, sh) : v;
    };
    for (; ow + 16 <= OW; ow += 16) {
      const __m512 a0 = load(r0 + 2 * ow), a1 = load(r0 + 2 * ow + 16);
      const __m512 b0 = load(r1 + 2 * ow), b1 = load(r1 + 2 * ow + 16);
      __m512 v = _mm512_permutex2var_ps(a0, ev, a1);
      __m512i best = _mm512_setzero_si512();
      const __m512 c[3] = {_mm512_permutex2var_ps(a0, od, a1), _mm512_permutex2var_ps(b0, ev, b1),
                           _mm512_permutex2var_ps(b0, od, b1)};
      for (int k = 0; k < 3; ++k) {
        const __mmask16 m = _mm512_cmp_ps_mask(c[k], v, _CMP_GT_OQ);
        v = _mm512_mask_mov_ps(v, m, c[k]);
        best = _mm512_mask_mov_epi32(best, m, _mm512_set1_epi32(k + 1));
      }
      _mm512_storeu_ps(yp + ow, v);
      _mm_storeu_si128(reinterpret_cast<__m128i*>(ap + ow), _mm512_cvtepi32_epi8(best));
    }
  }
#endif
  for (; ow < OW; ++ow) {
    uint8_t best = 0;
    T v = val(r0[2 * ow]);
    const T c1 = val(r0[2 * ow + 1]), c2 = val(r1[2 * ow]), c3 = val(r1[2 * ow + 1]);
    if (c1 > v) { v = c1; best = 1; }
    if (c2 > v) { v = c2; best = 2; }
    if (c3 > v) { v = c3; best = 3; }
    yp[ow] = v;
    ap[ow] = best;
  }
}

// The two input rows under one output row: each window's gradient at its argmax, zero elsewhere
// (columns [0, 2 OW)). Written as 0 + dy, as accumulating into a zeroed map would (-0 becomes +0).
template <class T>
inline void unpool_row(const T* d, const uint8_t* ap, int64_t OW, T* o0, T* o1) {
  int64_t ow = 0;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    const __m512i lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
    const __m512i hi = _mm512_add_epi32(lo, _mm512_set1_epi32(8));
    const __m512 zero = _mm512_setzero_ps();
    for (; ow + 16 <= OW; ow += 16) {
      const __m512 g = _mm512_loadu_ps(d + ow);
      const __m512i k = _mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(ap + ow)));
      auto pick = [&](int j) {
        const __mmask16 m = _mm512_cmpeq_epi32_mask(k, _mm512_set1_epi32(j));
        return _mm512_add_ps(zero, _mm512_maskz_mov_ps(m, g));
      };
      const __m512 e0 = pick(0), q0 = pick(1), e1 = pick(2), q1 = pick(3);
      _mm512_storeu_ps(o0 + 2 * ow, _mm512_permutex2var_ps(e0, lo, q0));
      _mm512_storeu_ps(o0 + 2 * ow + 16, _mm512_permutex2var_ps(e0, hi, q0));
      _mm512_storeu_ps(o1 + 2 * ow, _mm512_permutex2var_ps(e1, lo, q1));
      _mm512_storeu_ps(o1 + 2 * ow + 16, _mm512_permutex2var_ps(e1, hi, q1));
    }
  }
#endif
  for (; ow < OW; ++ow) {
    const uint8_t k = ap[ow];
    const T g = T(0) + d[ow];
    o0[2 * ow] = k == 0 ? g : T(0);
    o0[2 * ow + 1] = k == 1 ? g : T(0);
    o1[2 * ow] = k == 2 ? g : T(0);
    o1[2 * ow + 1] = k == 3 ? g : T(0);
  }
}

// A whole plane [H, W] from its pooled gradient and argmax ([H/2, W/2]): the dropped last row and
// column (odd H, W) get zeros. Every element is written.
template <class T>
inline void unpool_plane(const T* g, const uint8_t* ap, int64_t H, int64_t W, T* o) {
  const int64_t OH = H / 2, OW = W / 2;
  for (int64_t oh = 0; oh < OH; ++oh) {
    T* o0 = o + 2 * oh * W;
    T* o1 = o0 + W;
    unpool_row(g + oh * OW, ap + oh * OW, OW, o0, o1);
    if (W % 2) o0[W - 1] = o1[W - 1] = T(0);
  }
  if (H % 2) std::fill(o + (H - 1) * W, o + H * W, T(0));
}

}  // namespace evn::detail
