#pragma once
// Spatial padding of [N,C,H,W]: replicate (floats) or zeros (masks). pad_to_multiple splits the
// padding symmetrically, top = total / 2, bottom = the rest (EI-Nexus Padder).
#include "core/tensor.h"

namespace evn {

enum class PadMode { kReplicate, kZero };

struct Padding {
  int64_t top = 0, bottom = 0, left = 0, right = 0;
};

Padding pad_to_multiple(int64_t H, int64_t W, int64_t multiple);  // e.g. 260x346 -> 2,2,3,3

template <class T>
void pad2d_forward(const TensorT<T>& x, const Padding& p, PadMode mode, TensorT<T>& y);
// Adjoint: dx (overwritten) sums dy over every padded position that copied it.
template <class T>
void pad2d_backward(const TensorT<T>& dy, const Padding& p, PadMode mode, TensorT<T>& dx);

}  // namespace evn
