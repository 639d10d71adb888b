#pragma once
// depth_to_space (PyTorch pixel_shuffle): x [N, C*r*r, H, W] -> y [N, C, H*r, W*r],
// y[n, c, h*r + dy, w*r + dx] = x[n, c*r*r + dy*r + dx, h, w]. space_to_depth is its adjoint
// (and inverse).
#include "core/tensor.h"

namespace evn {

template <class T> void depth_to_space(const TensorT<T>& x, int64_t r, TensorT<T>& y);
template <class T> void space_to_depth(const TensorT<T>& y, int64_t r, TensorT<T>& x);

}  // namespace evn
