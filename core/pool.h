#pragma once
// Max-pool 2x2, stride 2, NCHW: y [N,C,H/2,W/2] (floor), argmax = flat index h*W + w in the input
// plane; ties keep the first maximum in row-major window order (as PyTorch CPU).
#include "core/tensor.h"

namespace evn {

template <class T>
void maxpool2x2_forward(const TensorT<T>& x, TensorT<T>& y, TensorT<int32_t>& argmax);
// dx (overwritten, input shape) gets dy routed to the argmax positions.
template <class T>
void maxpool2x2_backward(const TensorT<T>& dy, const TensorT<int32_t>& argmax, TensorT<T>& dx);

}  // namespace evn
