#pragma once
// Forward-only convolution for deployment: weights packed once at load time, bias, ReLU and a
// per-channel affine (an eval-mode BatchNorm after the ReLU) fused into the output stage, caller
// buffers, no allocation per call beyond per-thread scratch that grows once.
//   y[m, p] = scale[m] * act(b[m] + sum_k w[m, k] col[k, p]) + shift[m]
// Layout: one image, x [C, H, W] -> y [M, H, W] (stride 1, "same" zero padding, odd square kernel).
// forward_pixels (direct layers) and forward_tiles (Winograd layers) compute only a list of output
// pixels or 2x2 tiles (the sparse event path): each gets exactly the value the dense forward gives it.
#include <cmath>
#include <cstdint>
#include <vector>

#include "core/conv3x3_bf16.h"
#include "core/precision.h"
#include "core/tensor.h"
#include "core/winograd.h"
#include "core/winograd_c16.h"

namespace evn {

// Below this many input channels the transforms cost more than the multiplications they save
// (SuperPoint's conv1a has 1). The event branch's conv1a has 17: F(2x2) 13.8 against 20.0 ms
// direct at 480x640 (BM_InferenceConv, 2026-12-25; at 32 until then).
constexpr int64_t kWinogradMinChannels = 16;

// Per channel of x [C, H, W], the mean over rows 0, 8, 16, ... rounded to bf16: the offsets
// InferenceConv::set_input_offsets takes. The values are summed exactly, in fixed point
// (offset_fixed_point), so any order of adding them gives the same offsets: the sparse event path
// adds its computed pixels and its pattern's share and gets the dense path's bits.
constexpr int64_t kOffsetRowStride = 8;
inline int64_t offset_fixed_point(float v) {  // v in units of 2^-20, clamped to +-2^30 (NaN: 0)
  if (v != v) return 0;
  return std::llrint(static_cast<double>(std::fmin(std::fmax(v, -1073741824.f), 1073741824.f)) * 1048576.0);
}
float offset_from_fixed_point(__int128 sum, int64_t count);  // the mean, rounded to bf16
// The sum of offset_fixed_point over p[0, n); with dirty (optional, [n] bytes) only where it is
// set, the other positions counting clean[j % 2] instead (j from 0). AVX-512 where compiled in.
__int128 offset_row_sum(const float* p, int64_t n, const uint8_t* dirty = nullptr, const int64_t* clean = nullptr);
// dirty [H * W] (optional, with pattern [C * 4]): where it is 0 the value counted is
// pattern[4 c + 2 (y % 2) + x % 2] instead of x's memory (the sparse event path's clean pixels).
std::vector<float> channel_offsets(const float* x, int64_t C, int64_t H, int64_t W, const uint8_t* dirty = nullptr,
                                   const float* pattern = nullptr);

struct ConvEpilogue {
  bool relu = false;
  std::vector<float> scale, shift;  // empty: identity
};

class InferenceConv {
 public:
  InferenceConv() = default;
  // w [M, C, k, k], b [M] (empty: no bias); prec as set_precision (only its packings are made).
  InferenceConv(const Tensor& w, const Tensor& b, ConvEpilogue ep, Precision prec = Precision::kFp32);
  // bf16: weights packed once as bf16 pairs, every input tile rounded to bf16 in its packing, fp32
  // accumulation and epilogue (core/gemm_packed_bf16.h); fp32 where the kernel is not compiled in.
  // 3x3 layers run the direct kernel (core/conv3x3_bf16.h: no im2col, the dense rows and the sparse
  // pixels through the same lane sums), 1x1 layers the bf16 GEMM.
  void set_precision(Precision p);
  Precision precision() const { return prec_; }
  // 3x3 layers with at least kWinogradMinChannels inputs run Winograd F(2x2, 3x3) where the kernel
  // is compiled in (2.25x fewer multiplications): fp32 ones core/winograd.h's, bf16 ones with
  // inputs and outputs in multiples of 16 core/winograd_c16.h's (U and V rounded to bf16, 1.2-1.4x
  // the direct bf16 kernel). false: the direct path for every layer (for comparisons).
  void set_winograd(bool on) { winograd_on_ = on; }
  bool uses_winograd() const {
    return winograd_on_ && (prec_ == Precision::kFp32 ? !wg_.packed.empty() : !wc16_.words.empty());
  }
  // bf16 3x3 layers on the direct or the Winograd c16 kernel (takes_input_offsets()): later calls
  // round x - mu to bf16 instead of x (OutputStage::in_offset) and add conv(mu), over the whole 3x3
  // support, in double to the bias, so the result is the same convolution in exact arithmetic. A
  // per-channel offset the activations ride on then costs no bf16 bits: in a random network's deep
  // layers the channels' means are 10x their spread, and rounding them cost most of bf16's keypoint
  // agreement (README "Precision"). mu [C] (each rounded to bf16 here, so the border's -mu is exact),
  // or null: back to plain rounding, the same bits as before. Other layers ignore it.
  void set_input_offsets(const float* mu);
  bool takes_input_offsets() const { return prec_ == Precision::kBf16 && k_ == 3 && (!wpd_.empty() || !wc16_.words.empty()); }
  // Such a layer may run Winograd F(4x4, 3x3) instead (core/winograd.h: 4x fewer multiplications,
  // about 15x F(2x2)'s rounding error, still 2 orders below bf16's): forward and forward_rows only,
  // rows anchored at r0 (any r0: a band cut from a larger image equals that image's rows where r0
  // falls on its multiples of 4); forward_tiles is refused. The bf16 networks'
  // fp32 full-resolution layers use it; the fp32 networks keep F(2x2) (their outputs' 2e-5 contract).
  void set_winograd4(bool on);
  bool uses_winograd4() const {
    return winograd4_on_ && prec_ == Precision::kFp32 && uses_winograd() && !wg4_.packed.empty();
  }
  void forward(const float* x, int64_t H, int64_t W, float* y) const;
  // Output rows [r0, r1) only, each exactly as forward gives it (other rows untouched); on a
  // Winograd layer r0 and r1 are even (or r1 = H); on an F(4x4) one see set_winograd4.
  void forward_rows(const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1, float* y) const;
  void forward_pixels(const float* x, int64_t H, int64_t W, const std::vector<int32_t>& pixels, float* y) const;
  // Winograd layers (uses_winograd()): only the listed 2x2 output tiles (core/winograd.h's tile
  // index), each with exactly its dense values.
  // pool2: the 2x2 max-pool that follows fused into the output stage (OutputStage::pool2): y is
  // [M, H/2, W/2] and each listed tile writes its pooled value (H, W even).
  void forward_tiles(const float* x, int64_t H, int64_t W, const std::vector<int32_t>& tiles, float* y,
                     bool pool2 = false) const;
  // Winograd layers: the dense forward with that pool fused, y [M, H/2, W/2], equal bit for bit to
  // forward followed by the 2x2 max-pool (max(max(y00, y01), max(y10, y11))).
  void forward_pooled(const float* x, int64_t H, int64_t W, float* y) const;
  // Winograd layers (F(2x2) or F(4x4)): pooled rows [r0/2, r1/2) of y [M, H/2, W/2] only (r0, r1,
  // H, W even), each equal to forward_rows' rows [r0, r1) followed by the max-pool.
  void forward_rows_pooled(const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1, float* y) const;
  // Away from the image border, where the input is a 2-periodic pattern (p[channel * 4 + 2 * (y % 2)
  // + x % 2]), the output is one too, the same arithmetic as the dense forward giving it: returns
  // q[m * 4 + 2 * (y % 2) + x % 2]. A constant input is the pattern with four equal values.
  std::vector<float> pattern_response(const std::vector<float>& p) const;
  int64_t in_channels() const { return C_; }
  int64_t out_channels() const { return M_; }
  int64_t kernel() const { return k_; }
  double flops(int64_t H, int64_t W) const { return 2.0 * M_ * C_ * k_ * k_ * H * W; }

 private:
  int64_t M_ = 0, C_ = 0, k_ = 1;
  std::vector<float> w_, wp_, b_;  // w_ [M, K] row-major; wp_ packed (when the kernel is available)
  std::vector<uint32_t> wpb_;      // bf16-packed weights (precision kBf16)
  std::vector<uint32_t> wpd_;      // the same for the direct 3x3 kernel (precision kBf16, k = 3)
  Precision prec_ = Precision::kFp32;
  WinogradWeights wg_;  // U = G g G^T, packed (3x3 layers with enough inputs, AVX-512 builds)
  Winograd4Weights wg4_;  // the F(4x4, 3x3) form, made by set_winograd4(true)
  WinogradC16Weights wc16_;  // the bf16 F(2x2) form (precision kBf16, 3x3, C and M multiples of 16)
  bool winograd_on_ = true, winograd4_on_ = false;
  std::vector<double> wsum_;          // [M, C]: sum of w's 9 taps (made by the first set_input_offsets)
  std::vector<float> off_, bias_off_;  // set_input_offsets' mu (bf16 values) and b + conv(mu); empty: none
  ConvEpilogue ep_;
  OutputStage output_stage() const;  // ep_ and b_ as the kernels' fused output stage
  void epilogue(float* y, int64_t ldy, int64_t ncols) const;  // y [M, ncols] with row stride ldy
};

}  // namespace evn
