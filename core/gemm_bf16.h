#pragma once
// C[M,N] = A[M,K] B[N,K]^T with A, B rounded to bfloat16 and products accumulated in float32
// (AVX512_BF16 VDPBF16PS: twice the fp32 FMA rate). For similarity matrices of unit descriptors,
// where a relative input rounding of 2^-9 is acceptable. Row-major, lda/ldb >= K, ldc >= N.
#include <cstdint>

namespace evn {

bool bf16_gemm_available();  // compiled with AVX512_BF16 (else the call falls back to fp32 gemm)

void gemm_bf16_nt(int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B, int64_t ldb,
                  float* C, int64_t ldc);

}  // namespace evn
