#include "core/relu_batchnorm.h"

#include "core/gemm_packed_bf16.h"
#include "core/detail/channel_pass.h"
#include "core/detail/pool_row.h"
#include "core/parallel.h"

#include <algorithm>
#include <cmath>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif
#include <type_traits>
#include <vector>

namespace evn {

namespace {
inline double value(float v) { return v; }
inline double value(double v) { return v; }
inline double value(uint16_t h) { return bf16_to_float(h); }

// The ReLU + BN backward of one channel: dz = [r > 0] (a dy + b + g (r - mu)) (plane_dz below).
template <class T>
struct DzMap {
  T a, b, g, mu;
};

// One plane's backward sums and dz, in 8 double lanes (element i in lane i mod 8, each lane summed
// in order, then the lanes in order: thread-count independent), with explicit fused multiply-adds,
// so the AVX-512 body and the scalar tail (and the scalar build) give the same bits. The dense and
// the pooled backward both run these, on the same values: the same bits.
//   plane_sums: s0 += sum d, s1 += sum d (r - mu)
//   plane_dz:   o = [r > 0] fma(g, r - mu, fma(a, d, b)) (stored as D), *sdz += sum of the unrounded o
template <class T, class R>
void plane_sums(const T* d, const R* r, int64_t n, double mu, double& s0, double& s1) {
  double a0[8] = {0, 0, 0, 0, 0, 0, 0, 0}, a1[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    __m512d v0 = _mm512_setzero_pd(), v1 = _mm512_setzero_pd();
    const __m512d m = _mm512_set1_pd(mu);
    for (; i + 8 <= n; i += 8) {
      const __m512d dv = _mm512_cvtps_pd(_mm256_loadu_ps(d + i));
      __m512d rv;
      if constexpr (std::is_same_v<R, float>) rv = _mm512_cvtps_pd(_mm256_loadu_ps(r + i));
      else rv = _mm512_cvtps_pd(_mm256_castsi256_ps(_mm256_slli_epi32(
               _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(r + i))), 16)));
      v0 = _mm512_add_pd(v0, dv);
      v1 = _mm512_fmadd_pd(dv, _mm512_sub_pd(rv, m), v1);
    }
    _mm512_storeu_pd(a0, v0);
    _mm512_storeu_pd(a1, v1);
  }
#endif
  for (; i < n; ++i) {
    const double dv = static_cast<double>(d[i]);
    a0[i % 8] += dv;
    a1[i % 8] = std::fma(dv, static_cast<double>(value(r[i])) - mu, a1[i % 8]);
  }
  double t0 = 0, t1 = 0;
  for (int l = 0; l < 8; ++l) {
    t0 += a0[l];
    t1 += a1[l];
  }
  s0 += t0;
  s1 += t1;
}

template <class T, class R, class D>
void plane_dz(const T* d, const R* r, int64_t n, const DzMap<T>& f, D* o, double* sdz) {
  double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
#if defined(__AVX512F__)
  constexpr bool kVector = std::is_same_v<T, float> &&
#if defined(__AVX512BF16__)
                           true;
#else
                           !std::is_same_v<D, uint16_t>;
#endif
  if constexpr (kVector) {
    __m512d va = _mm512_setzero_pd();
    const __m512 a = _mm512_set1_ps(f.a), b = _mm512_set1_ps(f.b), g = _mm512_set1_ps(f.g), mu = _mm512_set1_ps(f.mu);
    for (; i + 16 <= n; i += 16) {
      const __m512 dv = _mm512_loadu_ps(d + i);
      __m512 rv;
      if constexpr (std::is_same_v<R, float>) rv = _mm512_loadu_ps(r + i);
      else rv = _mm512_castsi512_ps(_mm512_slli_epi32(
               _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(r + i))), 16));
      const __mmask16 pos = _mm512_cmp_ps_mask(rv, _mm512_setzero_ps(), _CMP_GT_OQ);
      const __m512 v = _mm512_maskz_mov_ps(pos, _mm512_fmadd_ps(g, _mm512_sub_ps(rv, mu), _mm512_fmadd_ps(a, dv, b)));
      if constexpr (std::is_same_v<D, uint16_t>) {
#if defined(__AVX512BF16__)
        _mm256_storeu_si256(reinterpret_cast<__m256i*>(o + i), (__m256i)_mm512_cvtneps_pbh(v));
#endif
      } else {
        _mm512_storeu_ps(o + i, v);
      }
      if (sdz) {
        va = _mm512_add_pd(va, _mm512_cvtps_pd(_mm512_castps512_ps256(v)));
        va = _mm512_add_pd(va, _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v), 1))));
      }
    }
    _mm512_storeu_pd(acc, va);
  }
#endif
  for (; i < n; ++i) {
    const T rv = static_cast<T>(value(r[i]));
    const T v = rv > T(0) ? std::fma(f.g, rv - f.mu, std::fma(f.a, d[i], f.b)) : T(0);
    if constexpr (std::is_same_v<D, uint16_t>) o[i] = float_to_bf16(static_cast<float>(v));
    else o[i] = v;
    acc[i % 8] += static_cast<double>(v);
  }
  if (sdz) {
    double t = 0;
    for (int l = 0; l < 8; ++l) t += acc[l];
    *sdz += t;
  }
}

// From channel c's sums {sum(dy), sum(dy (r - mean))}, this process's (local) and the whole
// batch's (global, with its count): writes dbeta, dgamma (the local share) and returns the dz map.
template <class T>
DzMap<T> channel_backward(int64_t c, const double* local, const double* global, double cnt, const TensorT<T>& gamma,
                          const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<T>& dgamma, TensorT<T>& dbeta) {
  const double mu = mean[c], is = invstd[c];
  dbeta[c] = static_cast<T>(local[0]);
  dgamma[c] = static_cast<T>(local[1] * is);
  const double sdy = global[0], sdyr = global[1] * is;
  const double k = gamma[c] * is;
  return {static_cast<T>(k), static_cast<T>(-k * sdy / cnt), static_cast<T>(-k * sdyr / cnt * is), static_cast<T>(mu)};
}
}  // namespace

namespace {
// The backward's two passes over the planes, dy plane (n, c) from dy_plane(n, c): a stored dy, a
// bf16 one widened into a cache-resident buffer, or a pooled gradient expanded there. The same
// values in the same lanes whichever it is, so the same bits.
template <class T, class R, class D, class DyPlane>
void backward_planes(const TensorT<R>& r, DyPlane&& dy_plane, const TensorT<T>& gamma, const TensorT<T>& mean,
                     const TensorT<T>& invstd, TensorT<D>& dz, TensorT<T>& dgamma, TensorT<T>& dbeta,
                     TensorT<T>* dbias) {
  const int64_t N = r.dim(0), C = r.dim(1), HW = r.dim(2) * r.dim(3);
  detail::channel_pass<2>(
      C, static_cast<double>(N * HW),
      [&](int64_t c, double* s) {  // sum(dy), sum(dy (r - mu))
        const double mu = mean[c];
        s[0] = s[1] = 0;
        for (int64_t n = 0; n < N; ++n) plane_sums(dy_plane(n, c), r.data() + (n * C + c) * HW, HW, mu, s[0], s[1]);
      },
      [&](int64_t c, const double* local, const double* global, double cnt) {
        const DzMap<T> f = channel_backward(c, local, global, cnt, gamma, mean, invstd, dgamma, dbeta);
        double sdz = 0;
        for (int64_t n = 0; n < N; ++n)
          plane_dz(dy_plane(n, c), r.data() + (n * C + c) * HW, HW, f, dz.data() + (n * C + c) * HW,
                   dbias ? &sdz : nullptr);
        if (dbias) (*dbias)[c] = static_cast<T>(sdz);
      });
}

template <class T, class R, class D>
void check_dense_backward(const char* op, const TensorT<R>& r, const Shape& dy, const TensorT<T>& gamma,
                          const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<D>& dz, TensorT<T>& dgamma,
                          TensorT<T>& dbeta, TensorT<T>* dbias) {
  check_ndim(op, "activation", r, 4);
  if (dy != r.shape()) fail(op, "grad_output has shape ", shape_str(dy), ", expected ", shape_str(r.shape()));
  check_shape(op, "grad_input", dz, r.shape());
  const int64_t C = r.dim(1);
  for (const TensorT<T>* v : {&gamma, &mean, &invstd, static_cast<const TensorT<T>*>(&dgamma),
                              static_cast<const TensorT<T>*>(&dbeta)})
    check_shape(op, "per-channel", *v, {C});
  if (dbias) check_shape(op, "grad_bias", *dbias, {C});
}
}  // namespace

template <class T, class R, class D>
void relu_batchnorm_train_backward(const TensorT<R>& r, const TensorT<T>& dy, const TensorT<T>& gamma,
                                   const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<D>& dz,
                                   TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias) {
  check_dense_backward("relu_batchnorm_train_backward", r, dy.shape(), gamma, mean, invstd, dz, dgamma, dbeta, dbias);
  const int64_t C = r.dim(1), HW = r.dim(2) * r.dim(3);
  backward_planes(r, [&](int64_t n, int64_t c) { return dy.data() + (n * C + c) * HW; }, gamma, mean, invstd, dz,
                  dgamma, dbeta, dbias);
}

template <class R, class D>
void relu_batchnorm_train_backward(const TensorT<R>& r, const TensorT<uint16_t>& dy, const Tensor& gamma,
                                   const Tensor& mean, const Tensor& invstd, TensorT<D>& dz, Tensor& dgamma,
                                   Tensor& dbeta, Tensor* dbias) {
  check_dense_backward("relu_batchnorm_train_backward", r, dy.shape(), gamma, mean, invstd, dz, dgamma, dbeta, dbias);
  const int64_t C = r.dim(1), HW = r.dim(2) * r.dim(3);
  auto widen = [&](int64_t n, int64_t c) {
    thread_local std::vector<float> d;
    d.resize(static_cast<size_t>(HW));
    const uint16_t* h = dy.data() + (n * C + c) * HW;
    for (int64_t i = 0; i < HW; ++i) d[static_cast<size_t>(i)] = bf16_to_float(h[i]);  // exact
    return static_cast<const float*>(d.data());
  };
  backward_planes(r, widen, gamma, mean, invstd, dz, dgamma, dbeta, dbias);
}

namespace {
// The pooled backward with the forward's argmax, or (argmax null) with each plane's window maxima
// found again from r through the BN affine (scale, shift): the forward's values and pool_row, so
// the forward's argmax bit for bit.
template <class T, class R, class D>
void pool_backward(const char* op, const TensorT<R>& r, const TensorT<T>& g, const TensorT<uint8_t>* argmax,
                   const T* scale, const T* shift, const TensorT<T>& gamma, const TensorT<T>& mean,
                   const TensorT<T>& invstd, TensorT<D>& dz, TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias) {
  check_ndim(op, "activation", r, 4);
  const int64_t N = r.dim(0), C = r.dim(1), H = r.dim(2), W = r.dim(3), OH = H / 2, OW = W / 2, P = OH * OW;
  check_shape(op, "pooled grad_output", g, {N, C, OH, OW});
  if (argmax && argmax->shape() != g.shape())
    fail(op, "argmax has shape ", shape_str(argmax->shape()), ", expected ", shape_str(g.shape()));
  check_shape(op, "grad_input", dz, r.shape());
  for (const TensorT<T>* v : {&gamma, &mean, &invstd, static_cast<const TensorT<T>*>(&dgamma),
                              static_cast<const TensorT<T>*>(&dbeta)})
    check_shape(op, "per-channel", *v, {C});
  if (dbias) check_shape(op, "grad_bias", *dbias, {C});
  const int64_t HW = H * W;
  // Each plane's dy (g at its window's maximum, 0 elsewhere) is expanded into a cache-resident
  // buffer, then summed and mapped exactly as relu_batchnorm_train_backward does with a stored dy:
  // the same values in the same lanes, so the same bits.
  auto expand = [&](int64_t n, int64_t c) {
    thread_local std::vector<T> dy, y, pooled;
    thread_local std::vector<uint8_t> am;
    dy.resize(static_cast<size_t>(HW));
    const uint8_t* ap = nullptr;
    if (argmax) {
      ap = argmax->data() + (n * C + c) * P;
    } else {
      y.resize(static_cast<size_t>(HW)), pooled.resize(static_cast<size_t>(OW)), am.resize(static_cast<size_t>(P));
      const R* rp = r.data() + (n * C + c) * HW;
      for (int64_t i = 0; i < HW; ++i) y[static_cast<size_t>(i)] = std::fma(static_cast<T>(value(rp[i])), scale[c], shift[c]);
      for (int64_t oh = 0; oh < OH; ++oh)
        detail::pool_row<false>(y.data() + 2 * oh * W, y.data() + (2 * oh + 1) * W, OW, pooled.data(), am.data() + oh * OW);
      ap = am.data();
    }
    detail::unpool_plane(g.data() + (n * C + c) * P, ap, H, W, dy.data());
    return static_cast<const T*>(dy.data());
  };
  backward_planes(r, expand, gamma, mean, invstd, dz, dgamma, dbeta, dbias);
}
}  // namespace

template <class T, class R, class D>
void relu_batchnorm_pool_train_backward(const TensorT<R>& r, const TensorT<T>& g, const TensorT<uint8_t>& argmax,
                                        const TensorT<T>& gamma, const TensorT<T>& mean, const TensorT<T>& invstd,
                                        TensorT<D>& dz, TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias) {
  pool_backward("relu_batchnorm_pool_train_backward", r, g, &argmax, static_cast<const T*>(nullptr),
                static_cast<const T*>(nullptr), gamma, mean, invstd, dz, dgamma, dbeta, dbias);
}

template <class R, class D>
void relu_batchnorm_pool_train_backward(const TensorT<R>& r, const Tensor& g, const Tensor& scale, const Tensor& shift,
                                        const Tensor& gamma, const Tensor& mean, const Tensor& invstd, TensorT<D>& dz,
                                        Tensor& dgamma, Tensor& dbeta, Tensor* dbias) {
  const char* op = "relu_batchnorm_pool_train_backward";
  check_shape(op, "scale", scale, {gamma.numel()});
  check_shape(op, "shift", shift, {gamma.numel()});
  pool_backward(op, r, g, static_cast<const TensorT<uint8_t>*>(nullptr), scale.data(), shift.data(), gamma, mean,
                invstd, dz, dgamma, dbeta, dbias);
}

template <class R>
void affine_channels(const R* r, int64_t n_images, int64_t C, int64_t HW, const float* scale, const float* shift,
                     float* out) {
  parallel_for(0, n_images * C, 1, [&](int64_t p0, int64_t p1) {
    for (int64_t p = p0; p < p1; ++p) {
      const float sc = scale[p % C], sh = shift[p % C];
      const R* rp = r + p * HW;
      float* o = out + p * HW;
      for (int64_t i = 0; i < HW; ++i) o[i] = std::fma(static_cast<float>(value(rp[i])), sc, sh);
    }
  });
}

template <class R>
void affine_maxpool2x2(const R* r, int64_t n_images, int64_t C, int64_t H, int64_t W, const float* scale,
                       const float* shift, float* y, uint8_t* argmax) {
  const int64_t OH = H / 2, OW = W / 2;
  if (OH < 1 || OW < 1) fail("affine_maxpool2x2", "planes of ", H, "x", W, " are smaller than 2x2");
  parallel_for(0, n_images * C, 1, [&](int64_t p0, int64_t p1) {
    std::vector<float> rows(std::is_same_v<R, float> ? 0 : static_cast<size_t>(2 * W));  // bf16 rows widened
    for (int64_t p = p0; p < p1; ++p) {
      const R* rp = r + p * H * W;
      for (int64_t oh = 0; oh < OH; ++oh) {
        const float* src;
        if constexpr (std::is_same_v<R, float>) {
          src = rp + 2 * oh * W;  // pooled in place
        } else {
          for (int64_t i = 0; i < 2 * W; ++i) rows[static_cast<size_t>(i)] = bf16_to_float(rp[2 * oh * W + i]);
          src = rows.data();
        }
        detail::pool_row<true>(src, src + W, OW, y + (p * OH + oh) * OW, argmax + (p * OH + oh) * OW, scale[p % C],
                               shift[p % C]);
      }
    }
  });
}

template void affine_maxpool2x2<float>(const float*, int64_t, int64_t, int64_t, int64_t, const float*, const float*,
                                       float*, uint8_t*);
template void affine_maxpool2x2<uint16_t>(const uint16_t*, int64_t, int64_t, int64_t, int64_t, const float*,
                                          const float*, float*, uint8_t*);

template void relu_batchnorm_pool_train_backward<float, float, float>(const Tensor&, const Tensor&, const TensorT<uint8_t>&,
    const Tensor&, const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<float, uint16_t, uint16_t>(const TensorT<uint16_t>&, const Tensor&,
    const TensorT<uint8_t>&, const Tensor&, const Tensor&, const Tensor&, TensorT<uint16_t>&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<float, float, uint16_t>(const Tensor&, const Tensor&,
    const TensorT<uint8_t>&, const Tensor&, const Tensor&, const Tensor&, TensorT<uint16_t>&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<float, uint16_t, float>(const TensorT<uint16_t>&, const Tensor&,
    const TensorT<uint8_t>&, const Tensor&, const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<double, double, double>(const TensorD&, const TensorD&,
    const TensorT<uint8_t>&, const TensorD&, const TensorD&, const TensorD&, TensorD&, TensorD&, TensorD&, TensorD*);
template void relu_batchnorm_pool_train_backward<uint16_t, uint16_t>(const TensorT<uint16_t>&, const Tensor&,
    const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, TensorT<uint16_t>&, Tensor&, Tensor&,
    Tensor*);
template void relu_batchnorm_pool_train_backward<uint16_t, float>(const TensorT<uint16_t>&, const Tensor&,
    const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<float, float>(const Tensor&, const Tensor&, const Tensor&,
    const Tensor&, const Tensor&, const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void affine_channels<float>(const float*, int64_t, int64_t, int64_t, const float*, const float*, float*);
template void affine_channels<uint16_t>(const uint16_t*, int64_t, int64_t, int64_t, const float*, const float*, float*);

template void relu_batchnorm_train_backward<float, float, float>(const Tensor&, const Tensor&, const Tensor&,
                                                                 const Tensor&, const Tensor&, Tensor&, Tensor&,
                                                                 Tensor&, Tensor*);
template void relu_batchnorm_train_backward<float, uint16_t, float>(const TensorT<uint16_t>&, const Tensor&,
                                                                    const Tensor&, const Tensor&, const Tensor&,
                                                                    Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<float, float, uint16_t>(const Tensor&, const Tensor&, const Tensor&,
                                                                    const Tensor&, const Tensor&, TensorT<uint16_t>&,
                                                                    Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<float, uint16_t, uint16_t>(const TensorT<uint16_t>&, const Tensor&,
                                                                       const Tensor&, const Tensor&, const Tensor&,
                                                                       TensorT<uint16_t>&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<uint16_t, uint16_t>(const TensorT<uint16_t>&, const TensorT<uint16_t>&,
                                                                 const Tensor&, const Tensor&, const Tensor&,
                                                                 TensorT<uint16_t>&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<uint16_t, float>(const TensorT<uint16_t>&, const TensorT<uint16_t>&,
                                                             const Tensor&, const Tensor&, const Tensor&, Tensor&,
                                                             Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<double, double, double>(const TensorD&, const TensorD&, const TensorD&,
                                                                    const TensorD&, const TensorD&, TensorD&,
                                                                    TensorD&, TensorD&, TensorD*);

}  // namespace evn
