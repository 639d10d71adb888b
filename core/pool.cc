#include "core/pool.h"

#include <algorithm>

#include "core/parallel.h"

namespace evn {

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
      T* yp = y.data() + nc * OH * OW;
      uint8_t* ap = argmax.data() + nc * OH * OW;
      for (int64_t oh = 0; oh < OH; ++oh) {
        const T* r0 = xp + 2 * oh * W;
        const T* r1 = r0 + W;
        for (int64_t ow = 0; ow < OW; ++ow) {
          uint8_t best = 0;
          T v = r0[2 * ow];
          if (r0[2 * ow + 1] > v) { v = r0[2 * ow + 1]; best = 1; }
          if (r1[2 * ow] > v) { v = r1[2 * ow]; best = 2; }
          if (r1[2 * ow + 1] > v) { v = r1[2 * ow + 1]; best = 3; }
          yp[oh * OW + ow] = v;
          ap[oh * OW + ow] = best;
        }
      }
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
      std::fill(o, o + H * W, T(0));
      const T* d = dy.data() + nc * P;
      const uint8_t* ap = argmax.data() + nc * P;
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          const uint8_t k = ap[oh * OW + ow];
          o[(2 * oh + (k >> 1)) * W + 2 * ow + (k & 1)] += d[oh * OW + ow];
        }
    }
  });
}

template void maxpool2x2_forward<float>(const Tensor&, Tensor&, TensorT<uint8_t>&);
template void maxpool2x2_forward<double>(const TensorD&, TensorD&, TensorT<uint8_t>&);
template void maxpool2x2_backward<float>(const Tensor&, const TensorT<uint8_t>&, Tensor&);
template void maxpool2x2_backward<double>(const TensorD&, const TensorT<uint8_t>&, TensorD&);

}  // namespace evn
