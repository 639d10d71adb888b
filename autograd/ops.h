#pragma once
// Differentiable ops over the core kernels. Each forward and its backward sit together in ops.cc.
// Tensors are NCHW unless stated; broadcasting: equal rank, each dim equal or 1 in one operand.
#include <string>
#include <vector>

#include "autograd/var.h"
#include "core/batchnorm.h"
#include "core/conv2d.h"
#include "core/pad.h"

namespace evn::ag {

// Convolution layer pieces. b may be an undefined Var (no bias).
// prec: the GEMMs' operand precision, forward and backward (core/precision.h).
template <class T> VarT<T> conv2d(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const Conv2dParams& p,
                                  Precision prec = Precision::kFp32);
template <class T> VarT<T> relu(const VarT<T>& x);  // max(0, x)
// A VGG block in train mode, fused: batchnorm2d(relu(conv2d(x, w, b))) with batch statistics
// (running stats updated when given), as the three ops give it. The ReLU runs in the conv's output
// stage; r = relu(conv + b) is saved (rounded to bf16 when prec is kBf16: half the memory). Lean
// (float): each activation is held once, as r: the output is a compact AffineValue over r
// (autograd/var.h) that the next block reads in place, and an input in that form is recomputed per
// chunk of images where a kernel needs it; on the bf16 path the BN output comes from the rounded r.
// How training holds activations (process-wide; default kFast):
// kFast: the fused block saves its input x and r (bf16 on the bf16 path); quickest.
// kLean: each activation held once (below), the block + max-pool fused, the block cache bounded at
//        the live peak: batch 32 at 256x256 in bf16 peaks at 1.43 GB RSS instead of 3.91 GB, at
//        ~30% more time per step (extra passes recomputing inputs, fresh pages on cache misses).
enum class ActivationMemory { kFast, kLean };
void set_activation_memory(ActivationMemory m);
ActivationMemory activation_memory();
ActivationMemory parse_activation_memory(const std::string& s, const char* what);  // "fast" | "lean"

template <class T>
VarT<T> conv_relu_bn_train(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const VarT<T>& gamma,
                           const VarT<T>& beta, TensorT<T>* running_mean, TensorT<T>* running_var,
                           const Conv2dParams& p, const BatchNormParams& bp, Precision prec = Precision::kFp32);
// maxpool2x2(conv_relu_bn_train(...)) as one op: the full-resolution BN output exists only a chunk
// of images at a time, and the backward feeds the pooled gradient straight into BN's backward.
template <class T>
VarT<T> conv_relu_bn_pool_train(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const VarT<T>& gamma,
                                const VarT<T>& beta, TensorT<T>* running_mean, TensorT<T>* running_var,
                                const Conv2dParams& p, const BatchNormParams& bp, Precision prec = Precision::kFp32);
// Train mode uses batch statistics and updates running stats (when given); eval uses running stats.
template <class T>
VarT<T> batchnorm2d(const VarT<T>& x, const VarT<T>& gamma, const VarT<T>& beta,
                    TensorT<T>* running_mean, TensorT<T>* running_var, bool training,
                    const BatchNormParams& p);
template <class T> VarT<T> maxpool2x2(const VarT<T>& x);
template <class T> VarT<T> softmax_channels(const VarT<T>& x);
template <class T> VarT<T> log_softmax_channels(const VarT<T>& x);
template <class T> VarT<T> depth_to_space(const VarT<T>& x, int64_t r);
template <class T> VarT<T> l2_normalize_channels(const VarT<T>& x, double eps = 1e-12);
// map [C,H,W], points [P,2] (u, v) in map units (core/bilinear.h) -> [P,C]; points are constants.
template <class T> VarT<T> bilinear_sample(const VarT<T>& map, const TensorT<T>& points);
// x [C,H,W] at integer pixels idx [P,2] = (col, row) -> [P,C]; out-of-range indices throw.
template <class T> VarT<T> gather_pixels(const VarT<T>& x, const std::vector<std::pair<int64_t, int64_t>>& idx);
template <class T> VarT<T> pad2d(const VarT<T>& x, const Padding& p, PadMode mode);

// Elementwise arithmetic with broadcasting.
template <class T> VarT<T> add(const VarT<T>& a, const VarT<T>& b);
template <class T> VarT<T> sub(const VarT<T>& a, const VarT<T>& b);
template <class T> VarT<T> mul(const VarT<T>& a, const VarT<T>& b);
template <class T> VarT<T> div(const VarT<T>& a, const VarT<T>& b);
template <class T> VarT<T> scale(const VarT<T>& a, T s);       // s * a
template <class T> VarT<T> add_scalar(const VarT<T>& a, T s);  // a + s
template <class T> VarT<T> square(const VarT<T>& a);
template <class T> VarT<T> abs(const VarT<T>& a);  // subgradient 0 at 0
template <class T> VarT<T> exp(const VarT<T>& a);
template <class T> VarT<T> log(const VarT<T>& a);

// Reductions. sum/mean -> shape [1]; sum_dim keeps the dim with size 1.
template <class T> VarT<T> sum(const VarT<T>& a);
template <class T> VarT<T> mean(const VarT<T>& a);
template <class T> VarT<T> sum_dim(const VarT<T>& a, int64_t dim);
// sum(a * mask) and sum(a * mask) / max(sum(mask), 1); mask is a constant broadcastable to a.
template <class T> VarT<T> masked_sum(const VarT<T>& a, const TensorT<T>& mask);
template <class T> VarT<T> masked_mean(const VarT<T>& a, const TensorT<T>& mask);

// Structure.
template <class T> VarT<T> concat_channels(const std::vector<VarT<T>>& xs);  // along dim 1
template <class T> VarT<T> slice(const VarT<T>& a, int64_t dim, int64_t start, int64_t end);
template <class T> VarT<T> reshape(const VarT<T>& a, const Shape& s);
// 2-D product: a [M,K] x (b [K,N] or, with trans_b, b [N,K]) -> [M,N] (similarity matrices).
template <class T> VarT<T> matmul(const VarT<T>& a, const VarT<T>& b, bool trans_b = false);
// a^T b for a [K, M], b [K, N] -> [M, N] (descriptor similarities from channel-major maps).
template <class T> VarT<T> matmul_tn(const VarT<T>& a, const VarT<T>& b);

template <class T> VarT<T> constant(TensorT<T> t) { return VarT<T>(std::move(t), false); }

}  // namespace evn::ag
