#pragma once
// Winograd F(2x2, 3x3) in bf16 on the channel-blocked layout (the step after core/winograd.h, which
// keeps NCHW and puts tiles in the vector lanes). Layout "c16" (MLAS's NCHWc with 16 channels):
//   x16[c / 16][h][w][c % 16], C a multiple of 16,
// so the lanes hold 16 channels of one pixel and both transforms are plain vector adds, no
// shuffles. Per 2x2 output tile (rows 2ty, 2ty+1, columns 2tx, 2tx+1; 4x4 input patch from row
// 2ty-1, column 2tx-1, zero outside the image):
//   Y = A^T [ sum_c U[m][c] ⊙ V[c] ] A,  U = G g G^T (double, rounded to bf16 once),
//   V = B^T d B (fp32, rounded to bf16 once),
// the sum over c as VDPBF16PS dot products of channel pairs, fp32 accumulation, channels in
// ascending pairs; bias and optional ReLU in the output transform. Every tile is computed alone
// from its patch (same bits whatever the split or thread count). Error: within the bound that
// tests/core/winograd_c16_test.cc derives ((2u + u^2 + fp32 terms) x the sum of the magnitudes,
// u = 2^-8).
#include <cstdint>
#include <vector>

#include "core/output_stage.h"

namespace evn {

// NCHW [C, H, W] <-> c16 [C/16, H, W, 16] (one image; C % 16 == 0). Exact copies.
void nchw_to_c16(const float* x, int64_t C, int64_t H, int64_t W, float* x16);
void c16_to_nchw(const float* x16, int64_t C, int64_t H, int64_t W, float* x);

// True when the AVX512_BF16 kernel is compiled in (callers keep the direct kernels otherwise).
bool winograd_c16_available();

// U of w [M, C, 3, 3] packed for the kernel: word ((xi * C/2 + k) * M + m) holds
// bf16(U[xi][m][2k]) | bf16(U[xi][m][2k+1]) << 16 (xi = 4 i + j). transpose_flip: the weights of
// the gradient-input convolution instead (C outputs, M inputs, w[m][c] flipped in space), so
// dx = conv(dy, those) runs on the same kernel.
struct WinogradC16Weights {
  int64_t M = 0, C = 0;  // the packed convolution's outputs and inputs
  std::vector<uint32_t> words;
};
// M (outputs) and C (inputs) of the packed convolution: multiples of 16; throws with the values.
WinogradC16Weights winograd_c16_weights(const float* w, int64_t M, int64_t C, bool transpose_flip = false);

// One image: x16 [C/16, H, W, 16] -> y16 [M/16, H, W, 16] = act(conv3x3(x, w) + bias), stride 1,
// zero padding 1; bias [M] or null. Parallel over tile rows.
void winograd_c16_conv3x3(const WinogradC16Weights& u, const float* x16, int64_t H, int64_t W, const float* bias,
                          bool relu, float* y16);

// The same convolution on NCHW tensors x [C, H, W] -> y [M, H, W], with the inference output stage
// (core/output_stage.h; pool2: y [M, H/2, W/2], each tile's max, H and W even): each run of up to 24
// tiles of a tile row packs its input rows into c16 form (a 16 x 16 transpose per 16 channels x 16
// pixels) and writes its output rows back through the same transposes, so the network's layout does
// not change. Same arithmetic as winograd_c16_conv3x3 (the same bits when the output stage is bias
// + ReLU only), and every tile computed alone: the rows and tile forms give the dense values exactly.
void winograd_c16_conv3x3_nchw(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W, const OutputStage& ep,
                               float* y);
// Tile rows [ty0, ty1) only (output rows [2 ty0, 2 ty1), or pooled rows [ty0, ty1)).
void winograd_c16_conv3x3_nchw_rows(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W, int64_t ty0,
                                    int64_t ty1, const OutputStage& ep, float* y);
// Only the listed tiles (t = ty * ceil(W / 2) + tx, ascending): the sparse event path.
void winograd_c16_conv3x3_nchw_tiles(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W,
                                     const std::vector<int32_t>& tiles, const OutputStage& ep, float* y);

}  // namespace evn
