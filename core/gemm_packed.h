#pragma once
// Packed single-threaded SGEMM with our own AVX-512 micro-kernel (8 x 48 register tile):
//   C[M,N] = op(A)[M,K] op(B)[K,N] (+ bias[m]), or C += ... when accumulate.
// A is packed into 8-row panels Ap[M/8][K][8], B into 48-column panels Bp[N/48][K][48], both
// zero-padded at the tails, so the kernel streams contiguous memory. Pack the weights once per
// call and reuse them for every column tile (Eigen repacks them each time: PERF.md's 55% wall).
#include <cstddef>
#include <cstdint>

#include "core/gemm.h"

namespace evn {

constexpr int64_t kPackMR = 8;
constexpr int64_t kPackNR = 48;

// True when the kernel was compiled in (AVX-512F build); callers fall back to gemm_serial else.
bool packed_gemm_available();

inline size_t packed_a_floats(int64_t M, int64_t K) { return static_cast<size_t>((M + kPackMR - 1) / kPackMR * kPackMR * K); }
inline size_t packed_b_floats(int64_t K, int64_t N) { return static_cast<size_t>((N + kPackNR - 1) / kPackNR * kPackNR * K); }

// op(A) [M,K]: A stored [M,K] (kNo, lda >= K) or [K,M] (kYes, lda >= M).
void pack_a(Trans ta, int64_t M, int64_t K, const float* A, int64_t lda, float* Ap);
// op(B) [K,N]: B stored [K,N] (kNo, ldb >= N) or [N,K] (kYes, ldb >= K).
void pack_b(Trans tb, int64_t K, int64_t N, const float* B, int64_t ldb, float* Bp);

// bias may be null; with accumulate the bias is added on top of C as well; relu clamps the stored
// result at 0 (the conv + bias + ReLU output stage).
void gemm_packed(int64_t M, int64_t N, int64_t K, const float* Ap, const float* Bp, float* C,
                 int64_t ldc, const float* bias, bool accumulate, bool relu = false);

}  // namespace evn
