#include "core/softmax.h"

#include <cmath>
#include <vector>

#include "core/parallel.h"

namespace evn {
namespace {

// Runs fn(n, p0, p1) over (image, pixel block); pixel-contiguous loops vectorise over p.
template <class F>
void over_pixels(const Shape& s, F&& fn) {
  const int64_t HW = s[2] * s[3];
  constexpr int64_t kBlock = 256;
  const int64_t nb = (HW + kBlock - 1) / kBlock;
  parallel_for(0, s[0] * nb, 1, [&](int64_t a, int64_t b) {
    for (int64_t it = a; it < b; ++it) {
      const int64_t n = it / nb, p0 = (it % nb) * kBlock;
      fn(n, p0, std::min(HW, p0 + kBlock));
    }
  });
}

template <class T>
void forward(const char* op, const TensorT<T>& x, TensorT<T>& y, bool log) {
  check_ndim(op, "input", x, 4);
  check_shape(op, "output", y, x.shape());
  const int64_t C = x.dim(1), HW = x.dim(2) * x.dim(3);
  over_pixels(x.shape(), [&](int64_t n, int64_t p0, int64_t p1) {
    const int64_t L = p1 - p0;
    T mx[256], sum[256];
    const T* xb = x.data() + n * C * HW + p0;
    T* yb = y.data() + n * C * HW + p0;
    for (int64_t i = 0; i < L; ++i) { mx[i] = xb[i]; sum[i] = 0; }
    for (int64_t c = 1; c < C; ++c)
      for (int64_t i = 0; i < L; ++i) mx[i] = std::max(mx[i], xb[c * HW + i]);
    for (int64_t c = 0; c < C; ++c)
      for (int64_t i = 0; i < L; ++i) {
        const T e = std::exp(xb[c * HW + i] - mx[i]);
        if (!log) yb[c * HW + i] = e;
        sum[i] += e;
      }
    if (log) {
      for (int64_t i = 0; i < L; ++i) mx[i] += std::log(sum[i]);
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = 0; i < L; ++i) yb[c * HW + i] = xb[c * HW + i] - mx[i];
    } else {
      for (int64_t i = 0; i < L; ++i) sum[i] = T(1) / sum[i];
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = 0; i < L; ++i) yb[c * HW + i] *= sum[i];
    }
  });
}

template <class T>
void backward(const char* op, const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx, bool log) {
  check_ndim(op, "output", y, 4);
  check_shape(op, "grad_output", dy, y.shape());
  check_shape(op, "grad_input", dx, y.shape());
  const int64_t C = y.dim(1), HW = y.dim(2) * y.dim(3);
  over_pixels(y.shape(), [&](int64_t n, int64_t p0, int64_t p1) {
    const int64_t L = p1 - p0, off = n * C * HW + p0;
    const T* yb = y.data() + off;
    const T* db = dy.data() + off;
    T* ob = dx.data() + off;
    T s[256];
    for (int64_t i = 0; i < L; ++i) s[i] = 0;
    for (int64_t c = 0; c < C; ++c)
      for (int64_t i = 0; i < L; ++i) s[i] += log ? db[c * HW + i] : db[c * HW + i] * yb[c * HW + i];
    for (int64_t c = 0; c < C; ++c)
      for (int64_t i = 0; i < L; ++i) {
        const int64_t k = c * HW + i;
        ob[k] = log ? db[k] - std::exp(yb[k]) * s[i] : yb[k] * (db[k] - s[i]);
      }
  });
}

}  // namespace

template <class T> void softmax_channels_forward(const TensorT<T>& x, TensorT<T>& y) {
  forward("softmax_channels", x, y, false);
}
template <class T>
void softmax_channels_backward(const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx) {
  backward("softmax_channels_backward", y, dy, dx, false);
}
template <class T> void log_softmax_channels_forward(const TensorT<T>& x, TensorT<T>& y) {
  forward("log_softmax_channels", x, y, true);
}
template <class T>
void log_softmax_channels_backward(const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx) {
  backward("log_softmax_channels_backward", y, dy, dx, true);
}

#define EVN_INST(T)                                                                            \
  template void softmax_channels_forward<T>(const TensorT<T>&, TensorT<T>&);                   \
  template void softmax_channels_backward<T>(const TensorT<T>&, const TensorT<T>&, TensorT<T>&); \
  template void log_softmax_channels_forward<T>(const TensorT<T>&, TensorT<T>&);               \
  template void log_softmax_channels_backward<T>(const TensorT<T>&, const TensorT<T>&, TensorT<T>&);
EVN_INST(float)
EVN_INST(double)
#undef EVN_INST

}  // namespace evn
