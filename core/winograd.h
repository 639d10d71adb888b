#pragma once
// Winograd F(2x2, 3x3) convolution for inference (Lavin and Gray, "Fast Algorithms for
// Convolutional Neural Networks", 2016). One image x [C, H, W] -> y [M, H, W], 3x3 kernel, stride 1,
// "same" zero padding (cross-correlation, as Conv2d). Each 2x2 output tile (rows 2ty, 2ty+1,
// columns 2tx, 2tx+1) comes from its 4x4 input patch (rows 2ty-1 .. 2ty+2, columns likewise):
//   Y = A^T [ U ⊙ V ] A,  U = G g G^T (per m, c: once, at load),  V = B^T d B (per c, tile),
// so the sum over c is 16 GEMMs (one per transformed position xi = 4 i + j) of M x C x tiles:
// 2.25x fewer multiplications than the direct convolution, for a few ulp more rounding (bounded in
// kernels_test). Tiles are independent: any subset of tiles computed alone gives the dense
// values bit for bit. The epilogue is the inference one: y = scale * act(sum + bias) + shift.
#include <cstdint>
#include <vector>

#include "core/output_stage.h"

namespace evn {

// True when the AVX-512 kernel is compiled in; callers use the direct convolution otherwise.
bool winograd_available();

// U = G g G^T of w [M, C, 3, 3] (computed in double, rounded once), packed for the GEMM: 16
// consecutive A panels (core/gemm_packed.h), panel xi holding U[xi] as an M x C matrix.
struct WinogradWeights {
  int64_t M = 0, C = 0;
  std::vector<float> packed;
  std::vector<float> plain;  // U [16][M][C], for the reference
};
WinogradWeights winograd_weights(const float* w, int64_t M, int64_t C);


// Dense: every tile, parallel over chunks of tiles (one chunk's result does not depend on the split).
void winograd_conv3x3(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const OutputStage& ep, float* y);

// Only the listed tiles (t = ty * ceil(W / 2) + tx, ascending, no repeats): each listed tile gets
// exactly its dense values; other outputs are left as they are (the sparse event path).
void winograd_conv3x3_tiles(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const std::vector<int32_t>& tiles,
                            const OutputStage& ep, float* y);

// Only tile rows [ty0, ty1) (output rows [2 ty0, 2 ty1)), each with exactly its dense values.
void winograd_conv3x3_rows(const WinogradWeights& u, const float* x, int64_t H, int64_t W, int64_t ty0, int64_t ty1,
                           const OutputStage& ep, float* y);

// The same arithmetic written as plain scalar loops, operation for operation in the kernel's
// order (transforms, then the sum over c as one fma chain from 0): equal to winograd_conv3x3 bit
// for bit, and the naive statement of what it computes.
void winograd_conv3x3_reference(const WinogradWeights& u, const float* x, int64_t H, int64_t W,
                                const OutputStage& ep, float* y);

// Winograd F(4x4, 3x3), the same convolution with 4x4 output tiles from 6x6 input patches:
//   Y = A^T [ U ⊙ V ] A with Lavin and Gray's points (0, +-1, +-2, inf), 36 GEMMs of M x C x tiles,
// 4x fewer multiplications than the direct convolution (F(2x2) 2.25x) and fewer transformed values
// per output, for more rounding (the transforms' constants reach 8; bounded in winograd_test):
// the dense path where no tile list is needed. Tiles are anchored at row r0 and column 0: tile
// (k, tx) gives output rows r0 + 4k .. r0 + 4k + 3 and columns 4tx .. 4tx + 3, so a band of rows cut
// from a larger image gives that image's values wherever its r0 falls on that image's tile rows.
struct Winograd4Weights {
  int64_t M = 0, C = 0;
  std::vector<float> packed;  // 36 consecutive A panels, panel xi = 6 i + j holding U[xi] (M x C)
  std::vector<float> plain;   // U [36][M][C], for the reference
};
Winograd4Weights winograd4_weights(const float* w, int64_t M, int64_t C);

// Output rows [r0, r1) of y [M, H, W] (0 <= r0 <= r1 <= H; other rows untouched), parallel over
// chunks of tiles (the split does not change a bit). ep.pool2: y is [M, H/2, W/2] and gets pooled
// rows [r0/2, r1/2) in the max-pool's order (H, W, r0, r1 even), the full-resolution map never written.
void winograd4_conv3x3_rows(const Winograd4Weights& u, const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1,
                            const OutputStage& ep, float* y);
// Scalar loops in the kernel's operation order: equal to winograd4_conv3x3_rows bit for bit.
void winograd4_conv3x3_rows_reference(const Winograd4Weights& u, const float* x, int64_t H, int64_t W, int64_t r0,
                                      int64_t r1, const OutputStage& ep, float* y);

}  // namespace evn
