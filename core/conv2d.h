#pragma once
// 2-D convolution (cross-correlation, as PyTorch), NCHW:
//   y[n,m,oh,ow] = b[m] + sum_{c,kh,kw} w[m,c,kh,kw] * x[n,c,oh*SH-PH+kh, ow*SW-PW+kw]
// x [N,C,H,W], w [M,C,KH,KW], b [M] (optional), y [N,M,OH,OW]. All outputs are overwritten.
#include "core/conv3x3_bf16.h"
#include "core/im2col.h"
#include "core/precision.h"
#include "core/tensor.h"

namespace evn {

struct Conv2dParams {
  int64_t stride_h = 1, stride_w = 1;
  int64_t pad_h = 0, pad_w = 0;
  void check() const;
  static Conv2dParams same3x3() { return {1, 1, 1, 1}; }
};

// Shape checks and the geometry; throws "[op] ..." with the actual shapes.
template <class T>
ConvShape conv2d_shape(const char* op, const TensorT<T>& x, const TensorT<T>& w,
                       const Conv2dParams& p);
Shape conv2d_output_shape(const Shape& x, const Shape& w, const Conv2dParams& p);

// prec: the GEMM operands' precision (core/precision.h); kBf16 is for float only (double throws)
// and runs fp32 where the bf16 kernel is not compiled in. The bias and db sums stay exact fp32.
// relu: y = max(0, conv + b), applied in the output stage (no extra pass).
template <class T>
void conv2d_forward(const TensorT<T>& x, const TensorT<T>& w, const TensorT<T>* b,
                    const Conv2dParams& p, TensorT<T>& y, Precision prec = Precision::kFp32, bool relu = false);

// dx = d(loss)/dx given dy = d(loss)/dy.
template <class T>
void conv2d_backward_input(const TensorT<T>& dy, const TensorT<T>& w, const Conv2dParams& p,
                           TensorT<T>& dx, Precision prec = Precision::kFp32);

// dw (and db if given) = d(loss)/dw, summed over the batch in a fixed order.
template <class T>
void conv2d_backward_weight(const TensorT<T>& x, const TensorT<T>& dy, const Conv2dParams& p,
                            TensorT<T>& dw, TensorT<T>* db, Precision prec = Precision::kFp32);

// The bf16 direct 3x3 path (stride 1, padding 1) with operands in the forms training keeps them
// (Bf16Source: bf16 bits, a BatchNorm affine over them), so no fp32 copy of x or dy is made; the
// same bits as the calls above on the values the sources describe. x has shape xs [N,C,H,W];
// conv2d_bf16_direct says whether forward and grad-input run here, conv2d_bf16_direct_weight_grad
// whether grad-weight does (W >= 16 and C % 16 == 0 or C >= 8; narrower maps and fewer channels
// keep the GEMM path).
bool conv2d_bf16_direct(const Shape& xs, const Shape& ws, const Conv2dParams& p);
bool conv2d_bf16_direct_weight_grad(const Shape& xs, const Shape& ws, const Conv2dParams& p);
void conv2d_forward_bf16(const Bf16Source& x, const Shape& xs, const Tensor& w, const Tensor* b, Tensor& y, bool relu);
// Training's forward with BatchNorm's statistics from the epilogue: y16 = the bf16 bits of
// conv2d_forward_bf16's output, sums [M][2] = per channel the sum and the sum of squares of its fp32
// values over the batch (conv3x3_direct_bf16_stats; images in order). No fp32 output is made.
void conv2d_forward_bf16_stats(const Bf16Source& x, const Shape& xs, const Tensor& w, const Tensor* b,
                               TensorT<uint16_t>& y16, std::vector<double>& sums, bool relu);
void conv2d_backward_input_bf16(const Bf16Source& dy, const Tensor& w, Tensor& dx);  // dx's shape is xs
// The same with dx written as bf16 bits: dx's fp32 values above, rounded to nearest even.
void conv2d_backward_input_bf16(const Bf16Source& dy, const Tensor& w, TensorT<uint16_t>& dx);
void conv2d_backward_weight_bf16(const Bf16Source& x, const Bf16Source& dy, const Shape& xs, Tensor& dw);

// FLOPs (2 x MACs) of one forward pass, for throughput counters.
double conv2d_flops(const Shape& x, const Shape& w, const Conv2dParams& p);

}  // namespace evn
