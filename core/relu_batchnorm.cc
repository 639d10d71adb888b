#include "core/relu_batchnorm.h"

#include "core/gemm_packed_bf16.h"
#include "core/detail/lane_sum.h"
#include "core/parallel.h"

namespace evn {

namespace {
inline double value(float v) { return v; }
inline double value(double v) { return v; }
inline double value(uint16_t h) { return bf16_to_float(h); }

using detail::lane_sum;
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
  const double cnt = static_cast<double>(N * HW);
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) {
      const double mu = mean[c], is = invstd[c];
      double sdy = 0, sdyr = 0;
      for (int64_t n = 0; n < N; ++n) {
        const R* rp = r.data() + (n * C + c) * HW;
        const T* d = dy.data() + (n * C + c) * HW;
        sdy += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]); });
        sdyr += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]) * (value(rp[i]) - mu); });
      }
      sdyr *= is;
      dbeta[c] = static_cast<T>(sdy);
      dgamma[c] = static_cast<T>(sdyr);
      const double k = gamma[c] * is;
      const T a = static_cast<T>(k), b = static_cast<T>(-k * sdy / cnt), g = static_cast<T>(-k * sdyr / cnt * is);
      const T muT = static_cast<T>(mu);
      double sdz = 0;
      for (int64_t n = 0; n < N; ++n) {
        const R* rp = r.data() + (n * C + c) * HW;
        const T* d = dy.data() + (n * C + c) * HW;
        T* o = dz.data() + (n * C + c) * HW;
        for (int64_t i = 0; i < HW; ++i) {
          const T rv = static_cast<T>(value(rp[i]));
          o[i] = rv > T(0) ? a * d[i] + b + g * (rv - muT) : T(0);
        }
        if (dbias) sdz += lane_sum(HW, [&](int64_t i) { return static_cast<double>(o[i]); });
      }
      if (dbias) (*dbias)[c] = static_cast<T>(sdz);
    }
  });
}

template void relu_batchnorm_train_backward<float, float>(const Tensor&, const Tensor&, const Tensor&, const Tensor&,
                                                          const Tensor&, Tensor&, Tensor&, Tensor&, Tensor*);
template void relu_batchnorm_train_backward<float, uint16_t>(const TensorT<uint16_t>&, const Tensor&, const Tensor&,
                                                             const Tensor&, const Tensor&, Tensor&, Tensor&, Tensor&,
                                                             Tensor*);
template void relu_batchnorm_train_backward<double, double>(const TensorD&, const TensorD&, const TensorD&,
                                                            const TensorD&, const TensorD&, TensorD&, TensorD&,
                                                            TensorD&, TensorD*);

}  // namespace evn
