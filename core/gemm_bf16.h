#pragma once
// C[M,N] = A[M,K] B[N,K]^T with A, B rounded to bfloat16 and products accumulated in float32
// (AVX512_BF16 VDPBF16PS: twice the fp32 FMA rate). For similarity matrices of unit descriptors,
// where a relative input rounding of 2^-9 is acceptable. Row-major, lda/ldb >= K, ldc >= N.
#include <cstdint>

namespace evn {

bool bf16_gemm_available();  // compiled with AVX512_BF16 (else the call falls back to fp32 gemm)

void gemm_bf16_nt(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                  float* C, int64_t ldc);

// The same product delivered block by block without storing C: visit(bm, bn, m0, n0, rows, cols,
// tile, ld) is called once per block of the fixed grid (bm = m0 / block_rows, bn = n0 / block_cols),
// from parallel tasks; tile is only valid during the call. For fused reductions (MNN matching).
constexpr int64_t kBf16BlockRows = 128, kBf16BlockCols = 192;
using Bf16BlockVisitor = void (*)(void* ctx, int64_t bm, int64_t bn, int64_t m0, int64_t n0, int64_t rows,
                                  int64_t cols, const float* tile, int64_t ld);
void gemm_bf16_nt_blocks(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                         Bf16BlockVisitor visit, void* ctx);

}  // namespace evn
