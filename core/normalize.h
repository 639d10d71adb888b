#pragma once
// L2 normalisation over channels of [N,C,H,W]: y = x / max(||x||_2, eps) (PyTorch F.normalize).
#include "core/tensor.h"

namespace evn {

template <class T>
void l2_normalize_channels_forward(const TensorT<T>& x, double eps, TensorT<T>& y, TensorT<T>& norm);
// norm: [N,1,H,W] from the forward. dx = (dy - y * sum_c(dy*y)) / norm where norm > eps, else dy/eps.
template <class T>
void l2_normalize_channels_backward(const TensorT<T>& y, const TensorT<T>& norm, const TensorT<T>& dy,
                                    double eps, TensorT<T>& dx);

}  // namespace evn
