#pragma once
// Direct 3x3 convolution (stride 1, zero padding 1) on bf16 channel pairs, without an im2col
// matrix. The input is packed once per image into pairs of channels per pixel with a zero border,
//   X2[1 + y][c/2][1 + x] = bf16(x[c even][y][x]) | bf16(x[c + 1][y][x]) << 16   (zero elsewhere;
//   row-major over image rows, so a tile's three input rows are three contiguous blocks),
// and the micro-kernel (8 output channels x 32 or 48 pixels of one output row, VDPBF16PS) reads each
// tap's operand straight from it: one pass over the input instead of nine. fp32 accumulation,
// bias and optional ReLU in the output stage. Summation order: taps outer, channel pairs inner
// (the im2col GEMM sums channels outer): both within the bf16 bound of core/gemm_packed_bf16.h.
#include <cstdint>
#include <vector>

#include "core/im2col.h"
#include "core/output_stage.h"

namespace evn {

// An operand of the kernels below in the form training keeps it: [N, C, H, W] as fp32 or as bf16
// bits, read through an optional per-channel affine v = fma(x, scale[c], shift[c]) (a BatchNorm
// output recomputed from its saved input, bit for bit as affine_channels computes it; the zero
// border stays zero, or holds pad) and rounded to bf16 once while packing: no fp32 copy is ever made.
struct Bf16Source {
  const float* f = nullptr;      // fp32 values, or
  const uint16_t* h = nullptr;   // bf16 bits
  const float* scale = nullptr;  // [C], with shift, or neither
  const float* shift = nullptr;
  const float* pad = nullptr;    // [C] or null (0): the value of the border's cells (no affine)
  Bf16Source() = default;
  explicit Bf16Source(const float* x, const float* sc = nullptr, const float* sh = nullptr) : f(x), scale(sc), shift(sh) {}
  explicit Bf16Source(const uint16_t* x, const float* sc = nullptr, const float* sh = nullptr) : h(x), scale(sc), shift(sh) {}
  Bf16Source offset(int64_t values) const {  // the same source from value `values` on (an image)
    Bf16Source o = *this;
    if (f) o.f += values;
    if (h) o.h += values;
    return o;
  }
};

// 3x3, stride 1, padding 1, and the AVX512_BF16 kernel compiled in.
bool conv3x3_direct_bf16_supported(const ConvShape& s);

// w [M, C, 3, 3] as bf16 pairs for the kernel: [M/8][tap][C/2][8], zero-padded. transpose_flip:
// the weights of the gradient-input convolution instead (C outputs, M inputs, w[m][c] flipped in
// space: dx = conv(dy, that)), packed straight from w.
std::vector<uint32_t> pack_conv3x3_weights_bf16(const float* w, int64_t M, int64_t C, bool transpose_flip = false);
// The same into out (conv3x3_weights_bf16_words words, every one written): the training step packs
// its changing weights into per-thread buffers that grow once, without fresh pages or zero-fill.
// The kernels below accept a packed vector at least that long.
int64_t conv3x3_weights_bf16_words(int64_t M, int64_t C, bool transpose_flip = false);
void pack_conv3x3_weights_bf16(const float* w, int64_t M, int64_t C, bool transpose_flip, uint32_t* out);

// One image: x [C, H, W] -> y [M, H, W] (row stride W), parallel over output row chunks.
void conv3x3_direct_bf16(const float* x, const ConvShape& s, const std::vector<uint32_t>& wpacked, int64_t M,
                         const float* bias, bool relu, float* y);
void conv3x3_direct_bf16(const Bf16Source& x, const ConvShape& s, const std::vector<uint32_t>& wpacked, int64_t M,
                         const float* bias, bool relu, float* y);

// Training's forward: relu(conv + bias) as bf16 bits y16 [M, H, W] (the bits the fp32 output above
// rounds to), and per channel the sum and the sum of squares of the fp32 values added to sums
// [M][2] (partials per 1 x 32/48 chunk from the tile's registers, summed in a fixed order):
// BatchNorm's statistics without an fp32 output to write and read back. sums may be null: then
// only the bf16 output (a gradient the next op reads as bf16).
void conv3x3_direct_bf16_stats(const Bf16Source& x, const ConvShape& s, const std::vector<uint32_t>& wpacked,
                               int64_t M, const float* bias, bool relu, uint16_t* y16, double* sums);

// With the inference output stage (core/output_stage.h) fused: output rows [r0, r1) only (only
// their input rows are packed; other rows untouched).
void conv3x3_direct_bf16_rows(const float* x, const ConvShape& s, const std::vector<uint32_t>& wpacked, int64_t M,
                              const OutputStage& ep, int64_t r0, int64_t r1, float* y);
// Only the listed output pixels (ascending within a row; the sparse event path), each computed by
// the same kernel lane sum as the dense call gives it, so with exactly its dense value.
void conv3x3_direct_bf16_runs(const float* x, const ConvShape& s, const std::vector<uint32_t>& wpacked, int64_t M,
                              const OutputStage& ep, const std::vector<int32_t>& pixels, float* y);

// Grad-weight of the same convolution in bf16, without an im2col matrix: dw [M, C, 3, 3] =
// sum over images and pixels of dz[m] x shifted by the tap. The reduction runs over pixel pairs
// along each output row: dz is packed once per image into pixel pairs (8 output channels a
// panel), x into pixel pairs with the channels innermost, in the two pair alignments the taps
// need (zero-bordered), and the 8 x 48 tile (8 output channels x 48 (tap, channel) columns) reads
// them in place for the whole 16-channel runs (the 48 columns of a tile then span whole runs). The
// C % 16 remaining channels (the 17-channel first layer's event mask) have their 9 C % 16 (tap,
// channel) columns built per pixel pair straight from x into their own block of whole 16-column
// groups, which two-panel tiles read; rows are split into at most 8 groups fixed by the shape, each
// summed in the tile's registers, the groups' partials then in order: the same bits at any thread
// count.
bool conv3x3_weight_grad_bf16_supported(const ConvShape& s);
void conv3x3_weight_grad_bf16(const float* x, const float* dz, int64_t N, const ConvShape& s, int64_t M, float* dw);
// x and dz in any form (dz without an affine).
void conv3x3_weight_grad_bf16(const Bf16Source& x, const Bf16Source& dz, int64_t N, const ConvShape& s, int64_t M,
                              float* dw);

}  // namespace evn
