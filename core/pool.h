#pragma once
// Max-pool 2x2, stride 2, NCHW: y [N,C,H/2,W/2] (floor), argmax = the maximum's place in its
// window, 2 * row + column (0..3; one byte, what the backward keeps); ties keep the first maximum
// in row-major window order (as PyTorch CPU).
#include "core/tensor.h"

namespace evn {

template <class T>
void maxpool2x2_forward(const TensorT<T>& x, TensorT<T>& y, TensorT<uint8_t>& argmax);
// dx (overwritten, input shape) gets dy routed to the argmax positions.
template <class T>
void maxpool2x2_backward(const TensorT<T>& dy, const TensorT<uint8_t>& argmax, TensorT<T>& dx);

}  // namespace evn
