#include "core/activation.h"

#include "core/parallel.h"

namespace evn {

namespace { constexpr int64_t kGrain = 1 << 15; }

template <class T> void relu_forward(const TensorT<T>& x, TensorT<T>& y) {
  check_shape("relu_forward", "output", y, x.shape());
  parallel_for(0, x.numel(), kGrain, [&](int64_t a, int64_t b) {
    const T* xp = x.data();
    T* yp = y.data();
    for (int64_t i = a; i < b; ++i) yp[i] = xp[i] > T(0) ? xp[i] : T(0);
  });
}

template <class T> void relu_backward(const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx) {
  check_shape("relu_backward", "grad_output", dy, y.shape());
  check_shape("relu_backward", "grad_input", dx, y.shape());
  parallel_for(0, y.numel(), kGrain, [&](int64_t a, int64_t b) {
    const T* yp = y.data();
    const T* d = dy.data();
    T* o = dx.data();
    for (int64_t i = a; i < b; ++i) o[i] = yp[i] > T(0) ? d[i] : T(0);
  });
}

template <class T> void bias_add_forward(const TensorT<T>& x, const TensorT<T>& b, TensorT<T>& y) {
  check_ndim("bias_add", "input", x, 4);
  check_shape("bias_add", "bias", b, {x.dim(1)});
  check_shape("bias_add", "output", y, x.shape());
  const int64_t C = x.dim(1), HW = x.dim(2) * x.dim(3);
  parallel_for(0, x.dim(0) * C, 4, [&](int64_t a, int64_t e) {
    for (int64_t nc = a; nc < e; ++nc) {
      const T bv = b[nc % C];
      const T* xp = x.data() + nc * HW;
      T* yp = y.data() + nc * HW;
      for (int64_t i = 0; i < HW; ++i) yp[i] = xp[i] + bv;
    }
  });
}

template <class T> void bias_add_backward(const TensorT<T>& dy, TensorT<T>& db) {
  check_ndim("bias_add_backward", "grad_output", dy, 4);
  check_shape("bias_add_backward", "grad_bias", db, {dy.dim(1)});
  const int64_t N = dy.dim(0), C = dy.dim(1), HW = dy.dim(2) * dy.dim(3);
  parallel_for(0, C, 1, [&](int64_t a, int64_t e) {
    for (int64_t c = a; c < e; ++c) {
      double s = 0;
      for (int64_t n = 0; n < N; ++n) {
        const T* d = dy.data() + (n * C + c) * HW;
        for (int64_t i = 0; i < HW; ++i) s += d[i];
      }
      db[c] = static_cast<T>(s);
    }
  });
}

#define EVN_INST(T)                                                                        \
  template void relu_forward<T>(const TensorT<T>&, TensorT<T>&);                           \
  template void relu_backward<T>(const TensorT<T>&, const TensorT<T>&, TensorT<T>&);       \
  template void bias_add_forward<T>(const TensorT<T>&, const TensorT<T>&, TensorT<T>&);    \
  template void bias_add_backward<T>(const TensorT<T>&, TensorT<T>&);
EVN_INST(float)
EVN_INST(double)
#undef EVN_INST

}  // namespace evn
