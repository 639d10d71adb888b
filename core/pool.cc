#include "core/pool.h"

#include <algorithm>
#include <type_traits>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "core/parallel.h"

namespace evn {

namespace {
// One output row of 2x2 windows from input rows r0, r1: ow in [0, OW). Strict > in window order
// keeps the first maximum, as the scalar loop; the vector body (16 windows) compares the same way
// (ordered greater-than), so both give the same bits, NaN included.
template <class T>
void pool_row(const T* r0, const T* r1, int64_t OW, T* yp, uint8_t* ap) {
  int64_t ow = 0;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    const __m512i ev = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    const __m512i od = _mm512_add_epi32(ev, _mm512_set1_epi32(1));
    for (; ow + 16 <= OW; ow += 16) {
      const __m512 a0 = _mm512_loadu_ps(r0 + 2 * ow), a1 = _mm512_loadu_ps(r0 + 2 * ow + 16);
      const __m512 b0 = _mm512_loadu_ps(r1 + 2 * ow), b1 = _mm512_loadu_ps(r1 + 2 * ow + 16);
      __m512 v = _mm512_permutex2var_ps(a0, ev, a1);
      __m512i best = _mm512_setzero_si512();
      const __m512 c1 = _mm512_permutex2var_ps(a0, od, a1), c2 = _mm512_permutex2var_ps(b0, ev, b1),
                   c3 = _mm512_permutex2var_ps(b0, od, b1);
      __mmask16 m = _mm512_cmp_ps_mask(c1, v, _CMP_GT_OQ);
      v = _mm512_mask_mov_ps(v, m, c1);
      best = _mm512_mask_mov_epi32(best, m, _mm512_set1_epi32(1));
      m = _mm512_cmp_ps_mask(c2, v, _CMP_GT_OQ);
      v = _mm512_mask_mov_ps(v, m, c2);
      best = _mm512_mask_mov_epi32(best, m, _mm512_set1_epi32(2));
      m = _mm512_cmp_ps_mask(c3, v, _CMP_GT_OQ);
      v = _mm512_mask_mov_ps(v, m, c3);
      best = _mm512_mask_mov_epi32(best, m, _mm512_set1_epi32(3));
      _mm512_storeu_ps(yp + ow, v);
      _mm_storeu_si128(reinterpret_cast<__m128i*>(ap + ow), _mm512_cvtepi32_epi8(best));
    }
  }
#endif
  for (; ow < OW; ++ow) {
    uint8_t best = 0;
    T v = r0[2 * ow];
    if (r0[2 * ow + 1] > v) { v = r0[2 * ow + 1]; best = 1; }
    if (r1[2 * ow] > v) { v = r1[2 * ow]; best = 2; }
    if (r1[2 * ow + 1] > v) { v = r1[2 * ow + 1]; best = 3; }
    yp[ow] = v;
    ap[ow] = best;
  }
}

// The two input rows under one output row: each window's gradient at its argmax, zero elsewhere
// (columns [0, 2 OW)). Written as 0 + dy, as accumulating into a zeroed map would (-0 becomes +0).
template <class T>
void unpool_row(const T* d, const uint8_t* ap, int64_t OW, T* o0, T* o1) {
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
}  // namespace

template <class T>
void maxpool2x2_forward(const TensorT<T>& x, TensorT<T>& y, TensorT<uint8_t>& argmax) {
  const char* op = "maxpool2x2_forward";
  check_ndim(op, "input", x, 4);
  const int64_t N = x.dim(0), C = x.dim(1), H = x.dim(2), W = x.dim(3), OH = H / 2, OW = W / 2;
  if (OH < 1 || OW < 1) fail(op, "input ", shape_str(x.shape()), " is smaller than 2x2");
  check_shape(op, "output", y, {N, C, OH, OW});
  if (argmax.shape() != y.shape()) fail(op, "argmax has shape ", shape_str(argmax.shape()),
                                        ", expected ", shape_str(y.shape()));
  parallel_for(0, N * C, 1, [&](int64_t a, int64_t b) {
    for (int64_t nc = a; nc < b; ++nc) {
      const T* xp = x.data() + nc * H * W;
      for (int64_t oh = 0; oh < OH; ++oh)
        pool_row(xp + 2 * oh * W, xp + (2 * oh + 1) * W, OW, y.data() + (nc * OH + oh) * OW,
                 argmax.data() + (nc * OH + oh) * OW);
    }
  });
}

template <class T>
void maxpool2x2_backward(const TensorT<T>& dy, const TensorT<uint8_t>& argmax, TensorT<T>& dx) {
  const char* op = "maxpool2x2_backward";
  check_ndim(op, "grad_input", dx, 4);
  const int64_t N = dx.dim(0), C = dx.dim(1), H = dx.dim(2), W = dx.dim(3);
  check_shape(op, "grad_output", dy, {N, C, H / 2, W / 2});
  if (argmax.shape() != dy.shape()) fail(op, "argmax shape ", shape_str(argmax.shape()));
  const int64_t OH = H / 2, OW = W / 2, P = OH * OW;
  parallel_for(0, N * C, 1, [&](int64_t a, int64_t b) {
    for (int64_t nc = a; nc < b; ++nc) {
      T* o = dx.data() + nc * H * W;
      for (int64_t oh = 0; oh < OH; ++oh) {
        T* o0 = o + 2 * oh * W;
        T* o1 = o0 + W;
        unpool_row(dy.data() + nc * P + oh * OW, argmax.data() + nc * P + oh * OW, OW, o0, o1);
        if (W % 2) o0[W - 1] = o1[W - 1] = T(0);  // the dropped last column
      }
      if (H % 2) std::fill(o + (H - 1) * W, o + H * W, T(0));  // the dropped last row
    }
  });
}

template void maxpool2x2_forward<float>(const Tensor&, Tensor&, TensorT<uint8_t>&);
template void maxpool2x2_forward<double>(const TensorD&, TensorD&, TensorT<uint8_t>&);
template void maxpool2x2_backward<float>(const Tensor&, const TensorT<uint8_t>&, Tensor&);
template void maxpool2x2_backward<double>(const TensorD&, const TensorT<uint8_t>&, TensorD&);

}  // namespace evn
