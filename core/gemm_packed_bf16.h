#pragma once
// Packed single-threaded GEMM with bf16 operands and fp32 accumulation, our own AVX512_BF16
// micro-kernel (VDPBF16PS, 8 x 48 register tile, the fp32 kernel's tile):
//   C[M,N] = op(A)[M,K] op(B)[K,N] (+ bias[m]), or C += ... when accumulate; C, bias in fp32.
// The fp32 operands are rounded to bf16 (round-to-nearest-even, denormals to signed zero, as the
// hardware's VCVTNE2PS2BF16) inside the packing, never in a separate pass. Packed layout: pairs of
// consecutive k in one uint32 (low half = even k), A in 8-row panels Ap[M/8][K/2][8], B in
// 48-column panels Bp[N/48][K/2][48], zero-padded at every tail (odd K included).
// Error bound (derived in tests/core/kernels_test.cc): |C - C_exact| <= (2u + u^2 + g_K (1 + u)^2)
// sum_k |a_ik b_kj| with u = 2^-8 and g_K = K 2^-24 / (1 - K 2^-24), plus the flushed denormals.
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "core/gemm.h"
#include "core/gemm_packed.h"
#include "core/im2col.h"

namespace evn {

// True when the AVX512_BF16 kernel was compiled in (and so runs: -march=native builds).
bool bf16_packed_available();

// The hardware rounding in scalar code: nearest-even, NaN kept quiet, denormals to signed zero.
// (Inline: called per element in the fused passes.)
inline uint16_t float_to_bf16(float x) {
  uint32_t u;
  std::memcpy(&u, &x, sizeof u);
  const uint32_t exp = u & 0x7f800000u, man = u & 0x007fffffu;
  if (exp == 0) return static_cast<uint16_t>((u >> 16) & 0x8000u);                   // zero, denormal: signed zero
  if (exp == 0x7f800000u && man) return static_cast<uint16_t>((u >> 16) | 0x0040u);  // quiet NaN
  u += 0x7fffu + ((u >> 16) & 1u);  // nearest even (infinity stays infinity; overflow rounds to it)
  return static_cast<uint16_t>(u >> 16);
}
inline float bf16_to_float(uint16_t h) {
  const uint32_t u = static_cast<uint32_t>(h) << 16;
  float x;
  std::memcpy(&x, &u, sizeof x);
  return x;
}
inline float round_to_bf16(float x) { return bf16_to_float(float_to_bf16(x)); }
// out[i] = float_to_bf16(x[i]) for i < n: VCVTNEPS2BF16 where compiled in (the same rounding).
void floats_to_bf16(const float* x, int64_t n, uint16_t* out);

inline size_t packed_a_bf16_words(int64_t M, int64_t K) {
  return static_cast<size_t>((M + kPackMR - 1) / kPackMR * kPackMR * ((K + 1) / 2));
}
inline size_t packed_b_bf16_words(int64_t K, int64_t N) {
  return static_cast<size_t>((N + kPackNR - 1) / kPackNR * kPackNR * ((K + 1) / 2));
}

// op(A) [M,K]: A stored [M,K] (kNo, lda >= K) or [K,M] (kYes, lda >= M).
void pack_a_bf16(Trans ta, int64_t M, int64_t K, const float* A, int64_t lda, uint32_t* Ap);
// op(B) [K,N]: B stored [K,N] (kNo, ldb >= N) or [N,K] (kYes, ldb >= K).
void pack_b_bf16(Trans tb, int64_t K, int64_t N, const float* B, int64_t ldb, uint32_t* Bp);

// im2col fused into the B packing: columns [p0, p1) of image x's im2col matrix (core/im2col.h)
// packed straight from x, with the same words as im2col followed by pack_b_bf16(kNo) (tested), and
// no fp32 column buffer. Stride 1 only (s.SH == s.SW == 1); any padding and kernel size.
void pack_b_bf16_im2col(const float* x, const ConvShape& s, int64_t p0, int64_t p1, uint32_t* Bp);

// bias may be null; with accumulate the bias is added on top of C as well; relu clamps at 0.
void gemm_packed_bf16(int64_t M, int64_t N, int64_t K, const uint32_t* Ap, const uint32_t* Bp, float* C,
                      int64_t ldc, const float* bias, bool accumulate, bool relu = false);

}  // namespace evn
