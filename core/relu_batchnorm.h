#pragma once
// The tail of a VGG block in training (METHOD A2: conv -> ReLU -> BatchNorm), fused. The ReLU is
// applied in the convolution's output stage, so only r = relu(conv(x) + b) exists; the forward is
// batchnorm2d_train_forward over r. The backward takes r (fp32, or rounded to bf16 for the bf16
// path: the saved activation at half the memory) and does BN backward, the ReLU mask and the conv
// bias gradient in two passes:
//   dr = gamma*is/cnt * (cnt*dy - sum(dy) - rhat*sum(dy*rhat)),  dz = dr * [r > 0],  db = sum(dz)
// NCHW; per-channel sums in double over fixed lanes (thread-count independent). dz may alias dy.
#include <cstdint>

#include "core/tensor.h"

namespace evn {

template <class T, class R>
void relu_batchnorm_train_backward(const TensorT<R>& r, const TensorT<T>& dy, const TensorT<T>& gamma,
                                   const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<T>& dz,
                                   TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias);

}  // namespace evn
