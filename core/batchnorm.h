#pragma once
// BatchNorm2d over NCHW with PyTorch semantics: train mode normalises with the biased batch
// variance and updates running stats with the unbiased one: r = (1 - momentum) r + momentum b.
#include "core/tensor.h"

namespace evn {

// Data-parallel training (one process per rank, each with a shard of the batch) needs the whole
// batch's statistics. When a reducer is set, the train-mode forward and backward kernels below hand
// it their per-channel partial sums (double) and element count, and it sums them over the
// processes in place, in a fixed order (train/ sets evn::dist's all-reduce). The per-channel
// gradients dgamma / dbeta stay this process's share (the trainer sums gradients over the ranks).
// Unset, the default: the batch is the process's own. Called from the thread running the kernel.
using ChannelSumReducer = void (*)(double* sums, size_t n);
void set_channel_sum_reducer(ChannelSumReducer reducer);  // nullptr: none
ChannelSumReducer channel_sum_reducer();

struct BatchNormParams {
  double momentum = 0.1;
  double eps = 1e-5;
  void check() const;
};

// Train mode. Writes y and the per-channel mean and inverse std (for the backward); updates the
// running stats when they are given (non-null). x_bf16 (float only, may be null) receives x rounded
// to bf16 in the same pass that writes y: the bf16 training path's saved activation.
// y = fma(x, scale[c], shift[c]) with scale = gamma * invstd, shift = beta - mean * scale; scale and
// shift (may be null) receive that affine, so y can be recomputed bit for bit from x later. y may be
// an undefined tensor: then only the statistics (and x_bf16, scale, shift) are written.
// pooled and argmax (both or neither) receive maxpool2x2_forward of y (core/pool.h: [N,C,H/2,W/2],
// the same bits) from the same pass, so a block followed by a pool need not store y at all.
template <class T>
void batchnorm2d_train_forward(const TensorT<T>& x, const TensorT<T>& gamma, const TensorT<T>& beta,
                               const BatchNormParams& p, TensorT<T>& y, TensorT<T>& mean,
                               TensorT<T>& invstd, TensorT<T>* running_mean,
                               TensorT<T>* running_var, TensorT<uint16_t>* x_bf16 = nullptr,
                               TensorT<T>* scale = nullptr, TensorT<T>* shift = nullptr,
                               TensorT<T>* pooled = nullptr, TensorT<uint8_t>* argmax = nullptr);

// The train-mode statistics from per-channel sums [C][2] (sum, sum of squares) of the `count`
// values per channel this process holds (the bf16 conv epilogue's, conv2d_forward_bf16_stats):
// mean, invstd, the affine (scale, shift) and the running stats as batchnorm2d_train_forward
// defines them, with the biased variance E[x^2] - mean^2 in double (one reduction when
// data-parallel). float only.
void batchnorm2d_train_stats(const double* sums, int64_t count, const Tensor& gamma, const Tensor& beta,
                             const BatchNormParams& p, Tensor& mean, Tensor& invstd, Tensor* running_mean,
                             Tensor* running_var, Tensor& scale, Tensor& shift);

// Backward of the train-mode forward, from its output y (xhat = (y - beta) / gamma is not used:
// we take x, mean and invstd so gamma = 0 stays exact).
template <class T>
void batchnorm2d_train_backward(const TensorT<T>& x, const TensorT<T>& dy, const TensorT<T>& gamma,
                                const TensorT<T>& mean, const TensorT<T>& invstd, TensorT<T>& dx,
                                TensorT<T>& dgamma, TensorT<T>& dbeta);

// Eval mode: y = gamma (x - running_mean) / sqrt(running_var + eps) + beta.
template <class T>
void batchnorm2d_eval_forward(const TensorT<T>& x, const TensorT<T>& gamma, const TensorT<T>& beta,
                              const TensorT<T>& running_mean, const TensorT<T>& running_var,
                              const BatchNormParams& p, TensorT<T>& y);

}  // namespace evn
