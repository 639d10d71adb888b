#include "core/batchnorm.h"

#include <cmath>

#include "core/gemm_packed_bf16.h"
#include "core/detail/lane_sum.h"
#include "core/parallel.h"

#include <type_traits>

namespace evn {

void BatchNormParams::check() const {
  if (!(momentum >= 0 && momentum <= 1) || !(eps > 0))
    fail("batchnorm2d", "invalid params momentum=", momentum, " eps=", eps, " (need 0<=m<=1, eps>0)");
}

namespace {
using detail::lane_sum;

template <class T>
void check_channels(const char* op, const TensorT<T>& x, const TensorT<T>& v, const char* name) {
  check_shape(op, name, v, {x.dim(1)});
}
}  // namespace

template <class T>
void batchnorm2d_train_forward(const TensorT<T>& x, const TensorT<T>& gamma, const TensorT<T>& beta,
                               const BatchNormParams& p, TensorT<T>& y, TensorT<T>& mean,
                               TensorT<T>& invstd, TensorT<T>* running_mean,
                               TensorT<T>* running_var, TensorT<uint16_t>* x_bf16, TensorT<T>* scale_out,
                               TensorT<T>* shift_out) {
  const char* op = "batchnorm2d_train_forward";
  if (x_bf16) {
    if constexpr (!std::is_same_v<T, float>) fail(op, "a bf16 copy is for float tensors only");
    check_shape(op, "bf16 copy", *x_bf16, x.shape());
  }
  p.check();
  check_ndim(op, "input", x, 4);
  for (auto* v : {&gamma, &beta}) check_channels(op, x, *v, "gamma/beta");
  check_channels(op, x, mean, "mean");
  check_channels(op, x, invstd, "invstd");
  const bool write_y = y.defined();
  if (write_y) check_shape(op, "output", y, x.shape());
  if (scale_out) check_channels(op, x, *scale_out, "scale");
  if (shift_out) check_channels(op, x, *shift_out, "shift");
  if (running_mean) check_channels(op, x, *running_mean, "running_mean");
  if (running_var) check_channels(op, x, *running_var, "running_var");
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3), cnt = N * HW;
  if (cnt < 2 && running_var)
    fail(op, "expected more than 1 value per channel in training, got input ", shape_str(x.shape()));
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) {
      // Two passes in double: exact enough for float and stable for large means.
      double s = 0;
      for (int64_t n = 0; n < N; ++n) {
        const T* xp = x.data() + (n * C + c) * HW;
        s += lane_sum(HW, [&](int64_t i) { return static_cast<double>(xp[i]); });
      }
      const double mu = s / static_cast<double>(cnt);
      double ss = 0;
      for (int64_t n = 0; n < N; ++n) {
        const T* xp = x.data() + (n * C + c) * HW;
        ss += lane_sum(HW, [&](int64_t i) {
          const double d = xp[i] - mu;
          return d * d;
        });
      }
      const double var = ss / static_cast<double>(cnt);
      const double is = 1.0 / std::sqrt(var + p.eps);
      mean[c] = static_cast<T>(mu);
      invstd[c] = static_cast<T>(is);
      const T scale = static_cast<T>(gamma[c] * is), shift = static_cast<T>(beta[c] - mu * gamma[c] * is);
      if (scale_out) (*scale_out)[c] = scale;
      if (shift_out) (*shift_out)[c] = shift;
      for (int64_t n = 0; n < N; ++n) {
        const T* xp = x.data() + (n * C + c) * HW;
        if (write_y) {  // fma: the recomputation from x (affine_channels) gives the same bits
          T* yp = y.data() + (n * C + c) * HW;
          for (int64_t i = 0; i < HW; ++i) yp[i] = std::fma(xp[i], scale, shift);
        }
        if constexpr (std::is_same_v<T, float>) {
          if (x_bf16) {
            uint16_t* hp = x_bf16->data() + (n * C + c) * HW;
            for (int64_t i = 0; i < HW; ++i) hp[i] = float_to_bf16(xp[i]);
          }
        }
      }
      if (running_mean)
        (*running_mean)[c] = static_cast<T>((1 - p.momentum) * (*running_mean)[c] + p.momentum * mu);
      if (running_var) {
        const double unbiased = cnt > 1 ? ss / static_cast<double>(cnt - 1) : var;
        (*running_var)[c] =
            static_cast<T>((1 - p.momentum) * (*running_var)[c] + p.momentum * unbiased);
      }
    }
  });
}

template <class T>
void batchnorm2d_train_backward(const TensorT<T>& x, const TensorT<T>& dy, const TensorT<T>& gamma,
                                const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<T>& dx,
                                TensorT<T>& dgamma, TensorT<T>& dbeta) {
  const char* op = "batchnorm2d_train_backward";
  check_ndim(op, "input", x, 4);
  check_shape(op, "grad_output", dy, x.shape());
  check_shape(op, "grad_input", dx, x.shape());
  for (const TensorT<T>* v : {&gamma, &mean, &invstd, static_cast<const TensorT<T>*>(&dgamma), static_cast<const TensorT<T>*>(&dbeta)}) check_channels(op, x, *v, "per-channel");
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  const double cnt = static_cast<double>(N * HW);
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) {
      const double mu = mean[c], is = invstd[c];
      double sdy = 0, sdyx = 0;
      for (int64_t n = 0; n < N; ++n) {
        const T* xp = x.data() + (n * C + c) * HW;
        const T* d = dy.data() + (n * C + c) * HW;
        sdy += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]); });
        sdyx += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]) * (xp[i] - mu); });
      }
      sdyx *= is;
      dbeta[c] = static_cast<T>(sdy);
      dgamma[c] = static_cast<T>(sdyx);
      // dx = gamma*is/cnt * (cnt*dy - sum(dy) - xhat*sum(dy*xhat))
      const double k = gamma[c] * is;
      const T a = static_cast<T>(k), b = static_cast<T>(-k * sdy / cnt),
              g = static_cast<T>(-k * sdyx / cnt * is);
      const T muT = static_cast<T>(mu);
      for (int64_t n = 0; n < N; ++n) {
        const T* xp = x.data() + (n * C + c) * HW;
        const T* d = dy.data() + (n * C + c) * HW;
        T* o = dx.data() + (n * C + c) * HW;
        for (int64_t i = 0; i < HW; ++i) o[i] = a * d[i] + b + g * (xp[i] - muT);
      }
    }
  });
}

template <class T>
void batchnorm2d_eval_forward(const TensorT<T>& x, const TensorT<T>& gamma, const TensorT<T>& beta,
                              const TensorT<T>& running_mean, const TensorT<T>& running_var,
                              const BatchNormParams& p, TensorT<T>& y) {
  const char* op = "batchnorm2d_eval_forward";
  p.check();
  check_ndim(op, "input", x, 4);
  for (auto* v : {&gamma, &beta, &running_mean, &running_var}) check_channels(op, x, *v, "per-channel");
  check_shape(op, "output", y, x.shape());
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  parallel_for(0, N * C, 1, [&](int64_t a0, int64_t a1) {
    for (int64_t nc = a0; nc < a1; ++nc) {
      const int64_t c = nc % C;
      const double is = 1.0 / std::sqrt(static_cast<double>(running_var[c]) + p.eps);
      const T scale = static_cast<T>(gamma[c] * is);
      const T shift = static_cast<T>(beta[c] - running_mean[c] * gamma[c] * is);
      const T* xp = x.data() + nc * HW;
      T* yp = y.data() + nc * HW;
      for (int64_t i = 0; i < HW; ++i) yp[i] = xp[i] * scale + shift;
    }
  });
}

#define EVN_INST(T)                                                                              \
  template void batchnorm2d_train_forward<T>(const TensorT<T>&, const TensorT<T>&,               \
                                             const TensorT<T>&, const BatchNormParams&,          \
                                             TensorT<T>&, TensorT<T>&, TensorT<T>&, TensorT<T>*, \
                                             TensorT<T>*, TensorT<uint16_t>*, TensorT<T>*,       \
                                             TensorT<T>*);                                       \
  template void batchnorm2d_train_backward<T>(const TensorT<T>&, const TensorT<T>&,              \
                                              const TensorT<T>&, const TensorT<T>&,              \
                                              const TensorT<T>&, TensorT<T>&, TensorT<T>&,       \
                                              TensorT<T>&);                                      \
  template void batchnorm2d_eval_forward<T>(const TensorT<T>&, const TensorT<T>&,                \
                                            const TensorT<T>&, const TensorT<T>&,                \
                                            const TensorT<T>&, const BatchNormParams&,           \
                                            TensorT<T>&);
EVN_INST(float)
EVN_INST(double)
#undef EVN_INST

}  // namespace evn
