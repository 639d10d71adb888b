#pragma once
// Elementwise ReLU and per-channel bias over NCHW tensors (any shape for ReLU).
#include "core/tensor.h"

namespace evn {

template <class T> void relu_forward(const TensorT<T>& x, TensorT<T>& y);
// dx = dy where y > 0 (y: the forward output, which is all the backward keeps).
template <class T> void relu_backward(const TensorT<T>& y, const TensorT<T>& dy, TensorT<T>& dx);

// y[n,c,h,w] = x[n,c,h,w] + b[c]; db[c] = sum_{n,h,w} dy.
template <class T> void bias_add_forward(const TensorT<T>& x, const TensorT<T>& b, TensorT<T>& y);
template <class T> void bias_add_backward(const TensorT<T>& dy, TensorT<T>& db);

}  // namespace evn
