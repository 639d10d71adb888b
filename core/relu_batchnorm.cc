#include "core/relu_batchnorm.h"

#include "core/gemm_packed_bf16.h"
#include "core/detail/channel_pass.h"
#include "core/detail/lane_sum.h"
#include "core/detail/pool_row.h"
#include "core/parallel.h"

#include <algorithm>
#include <cmath>
#include <type_traits>
#include <vector>

namespace evn {

namespace {
inline double value(float v) { return v; }
inline double value(double v) { return v; }
inline double value(uint16_t h) { return bf16_to_float(h); }

using detail::lane_sum;

// The ReLU + BN backward of one channel: dz = [r > 0] (a dy + b + g (r - mu)).
template <class T>
struct DzMap {
  T a, b, g, mu;
  T operator()(T rv, T d) const { return rv > T(0) ? a * d + b + g * (rv - mu) : T(0); }
};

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

template <class T, class R>
void relu_batchnorm_train_backward(const TensorT<R>& r, const TensorT<T>& dy, const TensorT<T>& gamma,
                                   const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<T>& dz,
                                   TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias) {
  const char* op = "relu_batchnorm_train_backward";
  check_ndim(op, "activation", r, 4);
  check_shape(op, "grad_output", dy, r.shape());
  check_shape(op, "grad_input", dz, r.shape());
  const int64_t N = r.dim(0), C = r.dim(1), HW = r.dim(2) * r.dim(3);
  for (const TensorT<T>* v : {&gamma, &mean, &invstd, static_cast<const TensorT<T>*>(&dgamma),
                              static_cast<const TensorT<T>*>(&dbeta)})
    check_shape(op, "per-channel", *v, {C});
  if (dbias) check_shape(op, "grad_bias", *dbias, {C});
  detail::channel_pass<2>(
      C, static_cast<double>(N * HW),
      [&](int64_t c, double* s) {  // sum(dy), sum(dy (r - mu))
        const double mu = mean[c];
        s[0] = s[1] = 0;
        for (int64_t n = 0; n < N; ++n) {
          const R* rp = r.data() + (n * C + c) * HW;
          const T* d = dy.data() + (n * C + c) * HW;
          s[0] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]); });
          s[1] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]) * (value(rp[i]) - mu); });
        }
      },
      [&](int64_t c, const double* local, const double* global, double cnt) {
        const DzMap<T> f = channel_backward(c, local, global, cnt, gamma, mean, invstd, dgamma, dbeta);
        double sdz = 0;
        for (int64_t n = 0; n < N; ++n) {
          const R* rp = r.data() + (n * C + c) * HW;
          const T* d = dy.data() + (n * C + c) * HW;
          T* o = dz.data() + (n * C + c) * HW;
          for (int64_t i = 0; i < HW; ++i) o[i] = f(static_cast<T>(value(rp[i])), d[i]);
          if (dbias) sdz += lane_sum(HW, [&](int64_t i) { return static_cast<double>(o[i]); });
        }
        if (dbias) (*dbias)[c] = static_cast<T>(sdz);
      });
}

template <class T, class R, class D>
void relu_batchnorm_pool_train_backward(const TensorT<R>& r, const TensorT<T>& g, const TensorT<uint8_t>& argmax,
                                        const TensorT<T>& gamma, const TensorT<T>& mean, const TensorT<T>& invstd,
                                        TensorT<D>& dz, TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias) {
  const char* op = "relu_batchnorm_pool_train_backward";
  check_ndim(op, "activation", r, 4);
  const int64_t N = r.dim(0), C = r.dim(1), H = r.dim(2), W = r.dim(3), OH = H / 2, OW = W / 2, P = OH * OW;
  check_shape(op, "pooled grad_output", g, {N, C, OH, OW});
  if (argmax.shape() != g.shape())
    fail(op, "argmax has shape ", shape_str(argmax.shape()), ", expected ", shape_str(g.shape()));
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
    thread_local std::vector<T> dy;
    dy.resize(static_cast<size_t>(HW));
    detail::unpool_plane(g.data() + (n * C + c) * P, argmax.data() + (n * C + c) * P, H, W, dy.data());
    return dy.data();
  };
  detail::channel_pass<2>(
      C, static_cast<double>(N * HW),
      [&](int64_t c, double* s) {  // sum(dy), sum(dy (r - mu))
        const double mu = mean[c];
        s[0] = s[1] = 0;
        for (int64_t n = 0; n < N; ++n) {
          const R* rp = r.data() + (n * C + c) * HW;
          const T* d = expand(n, c);
          s[0] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]); });
          s[1] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]) * (value(rp[i]) - mu); });
        }
      },
      [&](int64_t c, const double* local, const double* global, double count) {
        const DzMap<T> f = channel_backward(c, local, global, count, gamma, mean, invstd, dgamma, dbeta);
        double sdz = 0;
        for (int64_t n = 0; n < N; ++n) {
          const R* rp = r.data() + (n * C + c) * HW;
          const T* d = expand(n, c);
          D* o = dz.data() + (n * C + c) * HW;
          if constexpr (std::is_same_v<D, uint16_t>) {
            auto dzv = [&](int64_t i) { return f(static_cast<T>(value(rp[i])), d[i]); };
            if (dbias) sdz += lane_sum(HW, [&](int64_t i) { return static_cast<double>(dzv(i)); });
            for (int64_t i = 0; i < HW; ++i) o[i] = float_to_bf16(static_cast<float>(dzv(i)));
          } else {
            for (int64_t i = 0; i < HW; ++i) o[i] = f(static_cast<T>(value(rp[i])), d[i]);
            if (dbias) sdz += lane_sum(HW, [&](int64_t i) { return static_cast<double>(o[i]); });
          }
        }
        if (dbias) (*dbias)[c] = static_cast<T>(sdz);
      });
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

template void relu_batchnorm_pool_train_backward<float, float, float>(const Tensor&, const Tensor&, const TensorT<uint8_t>&,
    const Tensor&, const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<float, uint16_t, uint16_t>(const TensorT<uint16_t>&, const Tensor&,
    const TensorT<uint8_t>&, const Tensor&, const Tensor&, const Tensor&, TensorT<uint16_t>&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<float, uint16_t, float>(const TensorT<uint16_t>&, const Tensor&,
    const TensorT<uint8_t>&, const Tensor&, const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_pool_train_backward<double, double, double>(const TensorD&, const TensorD&,
    const TensorT<uint8_t>&, const TensorD&, const TensorD&, const TensorD&, TensorD&, TensorD&, TensorD&, TensorD*);
template void affine_channels<float>(const float*, int64_t, int64_t, int64_t, const float*, const float*, float*);
template void affine_channels<uint16_t>(const uint16_t*, int64_t, int64_t, int64_t, const float*, const float*, float*);

template void relu_batchnorm_train_backward<float, float>(const Tensor&, const Tensor&, const Tensor&, const Tensor&,
                                                          const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<float, uint16_t>(const TensorT<uint16_t>&, const Tensor&, const Tensor&,
                                                             const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&,
                                                             Tensor*);
template void relu_batchnorm_train_backward<double, double>(const TensorD&, const TensorD&, const TensorD&,
                                                            const TensorD&, const TensorD&, TensorD&, TensorD&,
                                                            TensorD&, TensorD*);

}  // namespace evn
