#include "core/pool.h"

#include "core/detail/pool_row.h"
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
      for (int64_t oh = 0; oh < OH; ++oh)
        detail::pool_row<false>(xp + 2 * oh * W, xp + (2 * oh + 1) * W, OW, y.data() + (nc * OH + oh) * OW,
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
  const int64_t P = (H / 2) * (W / 2);
  parallel_for(0, N * C, 1, [&](int64_t a, int64_t b) {
    for (int64_t nc = a; nc < b; ++nc)
      detail::unpool_plane(dy.data() + nc * P, argmax.data() + nc * P, H, W, dx.data() + nc * H * W);
  });
}

template void maxpool2x2_forward<float>(const Tensor&, Tensor&, TensorT<uint8_t>&);
template void maxpool2x2_forward<double>(const TensorD&, TensorD&, TensorT<uint8_t>&);
template void maxpool2x2_backward<float>(const Tensor&, const TensorT<uint8_t>&, Tensor&);
template void maxpool2x2_backward<double>(const TensorD&, const TensorT<uint8_t>&, TensorD&);

}  // namespace evn
