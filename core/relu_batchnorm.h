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

// dz as D: T, or uint16_t for bf16 bits (as below); with D = T it may alias dy.
template <class T, class R, class D>
void relu_batchnorm_train_backward(const TensorT<R>& r, const TensorT<T>& dy, const TensorT<T>& gamma,
                                   const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<D>& dz,
                                   TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias);

// The same with dy as bf16 bits (a gradient the bf16 grad-input kernel wrote so): the bits of the
// call above on dy's values.
template <class R, class D>
void relu_batchnorm_train_backward(const TensorT<R>& r, const TensorT<uint16_t>& dy, const Tensor& gamma,
                                   const Tensor& mean, const Tensor& invstd, TensorT<D>& dz, Tensor& dgamma,
                                   Tensor& dbeta, Tensor* dbias);

// The same backward when a 2x2 max-pool follows the block (its forward ran on y): g is the pooled
// gradient [N,C,H/2,W/2] and argmax the window index (core/pool.h) of each pooled value, so the
// full-resolution dy (g at each window's maximum, 0 elsewhere) is never stored. dz is written as
// D: float, or uint16_t for bf16 bits rounded to nearest even (what the bf16 GEMMs read anyway,
// at half the memory). dbias sums the unrounded dz. Gives the bits of maxpool2x2_backward followed
// by relu_batchnorm_train_backward (tested).
template <class T, class R, class D>
void relu_batchnorm_pool_train_backward(const TensorT<R>& r, const TensorT<T>& g, const TensorT<uint8_t>& argmax,
                                        const TensorT<T>& gamma, const TensorT<T>& mean, const TensorT<T>& invstd,
                                        TensorT<D>& dz, TensorT<T>& dgamma, TensorT<T>& dbeta, TensorT<T>* dbias);

// The same without a stored argmax (lean memory: no byte per pooled value kept): each plane's
// window maxima are found again from r through the forward's BN affine y = fma(r, scale[c],
// shift[c]) (affine_channels' values) with the pool's own comparisons, so exactly the argmax the
// forward's max-pool of y wrote, and the same bits.
template <class R, class D>
void relu_batchnorm_pool_train_backward(const TensorT<R>& r, const Tensor& g, const Tensor& scale, const Tensor& shift,
                                        const Tensor& gamma, const Tensor& mean, const Tensor& invstd, TensorT<D>& dz,
                                        Tensor& dgamma, Tensor& dbeta, Tensor* dbias);

// out[n,c,i] = fma(r[n,c,i], scale[c], shift[c]) over n_images images of C planes of HW values, r as
// float or as bf16 bits (uint16_t): a BatchNorm output recomputed from its saved input, bit for bit
// what batchnorm2d_train_forward wrote (it uses the same fma).
template <class R>
void affine_channels(const R* r, int64_t n_images, int64_t C, int64_t HW, const float* scale, const float* shift,
                     float* out);

// The 2x2 max-pool (core/pool.h: floor, argmax 2 * row + column, first maximum on ties) of that
// affine, without storing it: y [n_images, C, H/2, W/2] and argmax get exactly what affine_channels
// followed by maxpool2x2_forward give. Each plane's two input rows are widened in cache.
template <class R>
void affine_maxpool2x2(const R* r, int64_t n_images, int64_t C, int64_t H, int64_t W, const float* scale,
                       const float* shift, float* y, uint8_t* argmax);

}  // namespace evn
