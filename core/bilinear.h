#pragma once
// Bilinear sampling of a map [C,H,W] at sub-pixel points [P,2] = (u, v) in map units, where
// integer (u, v) is the centre of cell (row v, column u); out-of-map corners count as 0
// (grid_sample padding_mode='zeros'). out [P,C]. The adjoint scatters back into the map.
// Converting image pixels to map units (LightGlue's or SiLK's convention) is the caller's choice.
#include "core/tensor.h"

namespace evn {

template <class T>
void bilinear_sample(const TensorT<T>& map, const TensorT<T>& points, TensorT<T>& out);
// dmap += adjoint(dout); parallel over channels, points in order: deterministic.
template <class T>
void bilinear_sample_adjoint(const TensorT<T>& dout, const TensorT<T>& points, TensorT<T>& dmap);

}  // namespace evn
