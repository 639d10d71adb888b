#pragma once
// Softmax and log-softmax over the channel axis of [N,C,H,W] (the 65-way detector head).
#include "core/tensor.h"

namespace evn {

template <class T> void softmax_channels_forward(const TensorT<T>& x, TensorT<T>& y);
// dx = y * (dy - sum_c dy*y)
template <class T>
void softmax_channels_backward(const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx);
template <class T> void log_softmax_channels_forward(const TensorT<T>& x, TensorT<T>& y);
// dx = dy - exp(y) * sum_c dy
template <class T>
void log_softmax_channels_backward(const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx);

}  // namespace evn
