#include "core/normalize.h"

#include <algorithm>
#include <cmath>

#include "core/parallel.h"

namespace evn {

template <class T>
void l2_normalize_channels_forward(const TensorT<T>& x, double eps, TensorT<T>& y, TensorT<T>& norm) {
  const char* op = "l2_normalize_channels";
  check_ndim(op, "input", x, 4);
  check_shape(op, "output", y, x.shape());
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  check_shape(op, "norm", norm, {N, 1, x.dim(2), x.dim(3)});
  // Over (image, run of pixels): each pixel's sum runs over the channels in order whatever the
  // split, so a batch of one (an extraction's dense map) is parallel too, with the same values.
  constexpr int64_t kRun = 512;
  const int64_t runs = (HW + kRun - 1) / kRun;
  parallel_for(0, N * runs, 1, [&](int64_t a, int64_t b) {
    for (int64_t t = a; t < b; ++t) {
      const int64_t n = t / runs, i0 = (t % runs) * kRun, i1 = std::min(HW, i0 + kRun);
      const T* xb = x.data() + n * C * HW;
      T* yb = y.data() + n * C * HW;
      T* nb = norm.data() + n * HW;
      for (int64_t i = i0; i < i1; ++i) nb[i] = 0;
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = i0; i < i1; ++i) nb[i] += xb[c * HW + i] * xb[c * HW + i];
      for (int64_t i = i0; i < i1; ++i) nb[i] = std::sqrt(nb[i]);
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = i0; i < i1; ++i)
          yb[c * HW + i] = xb[c * HW + i] / std::max(nb[i], static_cast<T>(eps));
    }
  });
}

template <class T>
void l2_normalize_channels_backward(const TensorT<T>& y, const TensorT<T>& norm, const TensorT<T>& dy,
                                    double eps, TensorT<T>& dx) {
  const char* op = "l2_normalize_channels_backward";
  check_ndim(op, "output", y, 4);
  check_shape(op, "grad_output", dy, y.shape());
  check_shape(op, "grad_input", dx, y.shape());
  const int64_t N = y.dim(0), C = y.dim(1), HW = y.dim(2) * y.dim(3);
  check_shape(op, "norm", norm, {N, 1, y.dim(2), y.dim(3)});
  parallel_for(0, N, 1, [&](int64_t a, int64_t b) {
    std::vector<T> dot(static_cast<size_t>(HW));
    for (int64_t n = a; n < b; ++n) {
      const T* yb = y.data() + n * C * HW;
      const T* db = dy.data() + n * C * HW;
      const T* nb = norm.data() + n * HW;
      T* ob = dx.data() + n * C * HW;
      std::fill(dot.begin(), dot.end(), T(0));
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = 0; i < HW; ++i) dot[i] += db[c * HW + i] * yb[c * HW + i];
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = 0; i < HW; ++i) {
          const int64_t k = c * HW + i;
          // Below eps the op is x/eps: a linear map, so no projection term.
          ob[k] = nb[i] > eps ? (db[k] - yb[k] * dot[i]) / nb[i] : db[k] / static_cast<T>(eps);
        }
    }
  });
}

template void l2_normalize_channels_forward<float>(const Tensor&, double, Tensor&, Tensor&);
template void l2_normalize_channels_forward<double>(const TensorD&, double, TensorD&, TensorD&);
template void l2_normalize_channels_backward<float>(const Tensor&, const Tensor&, const Tensor&,
                                                    double, Tensor&);
template void l2_normalize_channels_backward<double>(const TensorD&, const TensorD&, const TensorD&,
                                                     double, TensorD&);

}  // namespace evn
