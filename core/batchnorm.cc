#include "core/batchnorm.h"

#include <algorithm>
#include <cmath>

#include "core/gemm_packed_bf16.h"
#include "core/detail/channel_pass.h"
#include "core/detail/lane_sum.h"
#include "core/detail/pool_row.h"
#include "core/parallel.h"

#include <type_traits>

namespace evn {

void BatchNormParams::check() const {
  if (!(momentum >= 0 && momentum <= 1) || !(eps > 0))
    fail("batchnorm2d", "invalid params momentum=", momentum, " eps=", eps, " (need 0<=m<=1, eps>0)");
}

namespace {
ChannelSumReducer g_reducer = nullptr;
}  // namespace

void set_channel_sum_reducer(ChannelSumReducer reducer) { g_reducer = reducer; }
ChannelSumReducer channel_sum_reducer() { return g_reducer; }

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
                               TensorT<T>* shift_out, TensorT<T>* pooled, TensorT<uint8_t>* argmax) {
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
  if (!pooled != !argmax) fail(op, "pooled output and argmax go together: got only the ", pooled ? "pooled output" : "argmax");
  if (pooled) {
    if (x.dim(2) < 2 || x.dim(3) < 2) fail(op, "input ", shape_str(x.shape()), " is smaller than 2x2: nothing to pool");
    const Shape ps{x.dim(0), x.dim(1), x.dim(2) / 2, x.dim(3) / 2};
    check_shape(op, "pooled output", *pooled, ps);
    if (argmax->shape() != ps) fail(op, "argmax has shape ", shape_str(argmax->shape()), ", expected ", shape_str(ps));
  }
  if (running_mean) check_channels(op, x, *running_mean, "running_mean");
  if (running_var) check_channels(op, x, *running_var, "running_var");
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3), cnt = N * HW;
  if (cnt < 2 && running_var && !channel_sum_reducer())  // data-parallel: the whole batch counts
    fail(op, "expected more than 1 value per channel in training, got input ", shape_str(x.shape()));
  auto plane = [&](int64_t n, int64_t c) { return x.data() + (n * C + c) * HW; };
  // Two passes in double: exact enough for float and stable for large means.
  detail::channel_pass2<1, 1>(
      C, static_cast<double>(cnt),
      [&](int64_t c, double* s) {
        s[0] = 0;
        for (int64_t n = 0; n < N; ++n) {
          const T* xp = plane(n, c);
          s[0] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(xp[i]); });
        }
      },
      [&](int64_t c, const double* s, double count, double* ss) {
        const double mu = s[0] / count;
        ss[0] = 0;
        for (int64_t n = 0; n < N; ++n) {
          const T* xp = plane(n, c);
          ss[0] += lane_sum(HW, [&](int64_t i) {
            const double d = xp[i] - mu;
            return d * d;
          });
        }
      },
      [&](int64_t c, const double* s, const double* ssp, double count) {
        const double mu = s[0] / count, ss = ssp[0];
        const double var = ss / count;
        const double is = 1.0 / std::sqrt(var + p.eps);
        mean[c] = static_cast<T>(mu);
        invstd[c] = static_cast<T>(is);
        const T scale = static_cast<T>(gamma[c] * is), shift = static_cast<T>(beta[c] - mu * gamma[c] * is);
        if (scale_out) (*scale_out)[c] = scale;
        if (shift_out) (*shift_out)[c] = shift;
        for (int64_t n = 0; n < N; ++n) {
          const T* xp = plane(n, c);
          if (write_y) {  // fma: the recomputation from x (affine_channels) gives the same bits
            T* yp = y.data() + (n * C + c) * HW;
            for (int64_t i = 0; i < HW; ++i) yp[i] = std::fma(xp[i], scale, shift);
          }
          if constexpr (std::is_same_v<T, float>) {
            if (x_bf16) {
              floats_to_bf16(xp, HW, x_bf16->data() + (n * C + c) * HW);
            }
          }
          if (pooled) {  // the plane is cache-hot from the passes above
            const int64_t H = x.dim(2), W = x.dim(3), OH = H / 2, OW = W / 2;
            T* pp = pooled->data() + (n * C + c) * OH * OW;
            uint8_t* ap = argmax->data() + (n * C + c) * OH * OW;
            for (int64_t oh = 0; oh < OH; ++oh)
              detail::pool_row<true>(xp + 2 * oh * W, xp + (2 * oh + 1) * W, OW, pp + oh * OW, ap + oh * OW, scale, shift);
          }
        }
        if (running_mean)
          (*running_mean)[c] = static_cast<T>((1 - p.momentum) * (*running_mean)[c] + p.momentum * mu);
        if (running_var) {
          const double unbiased = count > 1 ? ss / (count - 1) : var;
          (*running_var)[c] = static_cast<T>((1 - p.momentum) * (*running_var)[c] + p.momentum * unbiased);
        }
      });
}

void batchnorm2d_train_stats(const double* sums, int64_t count, const Tensor& gamma, const Tensor& beta,
                             const BatchNormParams& p, Tensor& mean, Tensor& invstd, Tensor* running_mean,
                             Tensor* running_var, Tensor& scale, Tensor& shift) {
  const char* op = "batchnorm2d_train_stats";
  p.check();
  const int64_t C = gamma.numel();
  for (const Tensor* v : {&beta, static_cast<const Tensor*>(&mean), static_cast<const Tensor*>(&invstd),
                          static_cast<const Tensor*>(&scale), static_cast<const Tensor*>(&shift)})
    check_shape(op, "per-channel", *v, {C});
  if (running_mean) check_shape(op, "running_mean", *running_mean, {C});
  if (running_var) check_shape(op, "running_var", *running_var, {C});
  if (count < 2 && running_var && !channel_sum_reducer())
    fail(op, "expected more than 1 value per channel in training, got ", count);
  detail::channel_pass<2>(
      C, static_cast<double>(count), [&](int64_t c, double* s) { s[0] = sums[2 * c], s[1] = sums[2 * c + 1]; },
      [&](int64_t c, const double*, const double* g, double n) {
        const double mu = g[0] / n, var = std::max(0.0, g[1] / n - mu * mu);
        const double is = 1.0 / std::sqrt(var + p.eps);
        mean[c] = static_cast<float>(mu);
        invstd[c] = static_cast<float>(is);
        // The same expressions as batchnorm2d_train_forward's affine.
        scale[c] = static_cast<float>(gamma[c] * is);
        shift[c] = static_cast<float>(beta[c] - mu * gamma[c] * is);
        if (running_mean) (*running_mean)[c] = static_cast<float>((1 - p.momentum) * (*running_mean)[c] + p.momentum * mu);
        if (running_var) {
          const double unbiased = n > 1 ? var * n / (n - 1) : var;
          (*running_var)[c] = static_cast<float>((1 - p.momentum) * (*running_var)[c] + p.momentum * unbiased);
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
  detail::channel_pass<2>(
      C, static_cast<double>(N * HW),
      [&](int64_t c, double* s) {  // sum(dy), sum(dy (x - mu))
        const double mu = mean[c];
        s[0] = s[1] = 0;
        for (int64_t n = 0; n < N; ++n) {
          const T* xp = x.data() + (n * C + c) * HW;
          const T* d = dy.data() + (n * C + c) * HW;
          s[0] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]); });
          s[1] += lane_sum(HW, [&](int64_t i) { return static_cast<double>(d[i]) * (xp[i] - mu); });
        }
      },
      [&](int64_t c, const double* local, const double* global, double cnt) {
        const double mu = mean[c], is = invstd[c];
        dbeta[c] = static_cast<T>(local[0]);
        dgamma[c] = static_cast<T>(local[1] * is);
        const double sdy = global[0], sdyx = global[1] * is;
        // dx = gamma*is/cnt * (cnt*dy - sum(dy) - xhat*sum(dy*xhat))
        const double k = gamma[c] * is;
        const T a = static_cast<T>(k), b = static_cast<T>(-k * sdy / cnt), g = static_cast<T>(-k * sdyx / cnt * is);
        const T muT = static_cast<T>(mu);
        for (int64_t n = 0; n < N; ++n) {
          const T* xp = x.data() + (n * C + c) * HW;
          const T* d = dy.data() + (n * C + c) * HW;
          T* o = dx.data() + (n * C + c) * HW;
          for (int64_t i = 0; i < HW; ++i) o[i] = a * d[i] + b + g * (xp[i] - muT);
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
                                             TensorT<T>*, TensorT<T>*, TensorT<uint8_t>*);       \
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
