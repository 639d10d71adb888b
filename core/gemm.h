#pragma once
// GEMM, row-major: C[M,N] = alpha * op(A)[M,K] * op(B)[K,N] + beta * C.
// op(A) = A (lda >= K) or A^T (A stored [K,M], lda >= M); likewise for B. ldc >= N.
#include <cstdint>

namespace evn {

enum class Trans { kNo, kYes };

// Single-threaded product (Eigen), for use inside an already-parallel task.
template <class T>
void gemm_serial(Trans ta, Trans tb, int64_t M, int64_t N, int64_t K, T alpha, const T* A,
                 int64_t lda, const T* B, int64_t ldb, T beta, T* C, int64_t ldc);

// Parallel over fixed column tiles of C (or row tiles when N is small): each task owns a block of
// C, so results are bit-identical at any thread count.
template <class T>
void gemm(Trans ta, Trans tb, int64_t M, int64_t N, int64_t K, T alpha, const T* A, int64_t lda,
          const T* B, int64_t ldb, T beta, T* C, int64_t ldc);

}  // namespace evn
