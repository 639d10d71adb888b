#pragma once
// Forward-only convolution for deployment: weights packed once at load time, bias, ReLU and a
// per-channel affine (an eval-mode BatchNorm after the ReLU) fused into the output stage, caller
// buffers, no allocation per call beyond per-thread scratch that grows once.
//   y[m, p] = scale[m] * act(b[m] + sum_k w[m, k] col[k, p]) + shift[m]
// Layout: one image, x [C, H, W] -> y [M, H, W] (stride 1, "same" zero padding, odd square kernel).
// forward_pixels computes only a list of output pixels (the sparse event path): each listed pixel
// gets exactly the value the dense forward gives it.
#include <cstdint>
#include <vector>

#include "core/precision.h"
#include "core/tensor.h"

namespace evn {

struct ConvEpilogue {
  bool relu = false;
  std::vector<float> scale, shift;  // empty: identity
};

class InferenceConv {
 public:
  InferenceConv() = default;
  // w [M, C, k, k], b [M] (empty: no bias).
  InferenceConv(const Tensor& w, const Tensor& b, ConvEpilogue ep);
  // bf16: weights packed once as bf16 pairs, every input tile rounded to bf16 in its packing, fp32
  // accumulation and epilogue (core/gemm_packed_bf16.h); fp32 where the kernel is not compiled in.
  void set_precision(Precision p);
  Precision precision() const { return prec_; }
  void forward(const float* x, int64_t H, int64_t W, float* y) const;
  void forward_pixels(const float* x, int64_t H, int64_t W, const std::vector<int32_t>& pixels, float* y) const;
  // The output where the whole k x k input neighbourhood (inside the image) equals c[channel].
  std::vector<float> constant_response(const std::vector<float>& c) const;
  int64_t in_channels() const { return C_; }
  int64_t out_channels() const { return M_; }
  int64_t kernel() const { return k_; }
  double flops(int64_t H, int64_t W) const { return 2.0 * M_ * C_ * k_ * k_ * H * W; }

 private:
  int64_t M_ = 0, C_ = 0, k_ = 1;
  std::vector<float> w_, wp_, b_;  // w_ [M, K] row-major; wp_ packed (when the kernel is available)
  std::vector<uint32_t> wpb_;      // bf16-packed weights (precision kBf16)
  Precision prec_ = Precision::kFp32;
  ConvEpilogue ep_;
  void epilogue(float* y, int64_t ldy, int64_t ncols) const;  // y [M, ncols] with row stride ldy
};

}  // namespace evn
