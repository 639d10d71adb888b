#include "core/gemm.h"

#include <Eigen/Core>
#include <algorithm>
#include <type_traits>
#include <vector>

#include "core/gemm_packed.h"
#include "core/parallel.h"

namespace evn {

template <class T>
void gemm_serial(Trans ta, Trans tb, int64_t M, int64_t N, int64_t K, T alpha, const T* A,
                 int64_t lda, const T* B, int64_t ldb, T beta, T* C, int64_t ldc) {
  using RM = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  using CM = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>;
  using S = Eigen::OuterStride<>;
  if (M == 0 || N == 0) return;
  Eigen::Map<RM, 0, S> c(C, M, N, S(ldc));
  if (beta == T(0)) c.setZero();
  else if (beta != T(1)) c *= beta;
  if (K == 0) return;
  // A^T stored [K,M] row-major is the same memory as A [M,K] column-major.
  auto run = [&](const auto& a) {
    if (tb == Trans::kNo) {
      Eigen::Map<const RM, 0, S> b(B, K, N, S(ldb));
      c.noalias() += alpha * a * b;
    } else {
      Eigen::Map<const CM, 0, S> b(B, K, N, S(ldb));
      c.noalias() += alpha * a * b;
    }
  };
  if (ta == Trans::kNo) run(Eigen::Map<const RM, 0, S>(A, M, K, S(lda)));
  else run(Eigen::Map<const CM, 0, S>(A, M, K, S(lda)));
}

namespace {
// Our micro-kernel for alpha = 1, beta in {0, 1}: the smaller operand is packed once, the larger
// one per tile inside each task (tiles have fixed bounds: same bits at any thread count).
bool gemm_packed_parallel(Trans ta, Trans tb, int64_t M, int64_t N, int64_t K, const float* A,
                          int64_t lda, const float* B, int64_t ldb, float beta, float* C, int64_t ldc) {
  if (!packed_gemm_available() || (beta != 0.f && beta != 1.f) || K < 8 || M < kPackMR || N < kPackNR)
    return false;
  const bool acc = beta == 1.f;
  if (N >= M) {
    std::vector<float> ap(packed_a_floats(M, K));
    pack_a(ta, M, K, A, lda, ap.data());
    // 2-D grid of (row block, column tile): a row block of packed A stays in L2 while a tile's
    // panels stream past it, and small N still splits into enough tasks.
    const int64_t mb = M > 256 ? 128 : M;
    const int64_t nt = N >= 4096 ? 10 * kPackNR : 4 * kPackNR;
    const int64_t mblocks = (M + mb - 1) / mb, ntiles = (N + nt - 1) / nt;
    parallel_for(0, mblocks * ntiles, 1, [&](int64_t i0, int64_t i1) {
      thread_local std::vector<float> bp;
      for (int64_t it = i0; it < i1; ++it) {
        const int64_t m0 = (it % mblocks) * mb, m1 = std::min(M, m0 + mb);
        const int64_t n0 = (it / mblocks) * nt, n1 = std::min(N, n0 + nt);
        bp.resize(std::max(bp.size(), packed_b_floats(K, n1 - n0)));
        pack_b(tb, K, n1 - n0, tb == Trans::kNo ? B + n0 : B + n0 * ldb, ldb, bp.data());
        gemm_packed(m1 - m0, n1 - n0, K, ap.data() + m0 * K, bp.data(), C + m0 * ldc + n0, ldc, nullptr, acc);
      }
    });
  } else {
    std::vector<float> bp(packed_b_floats(K, N));
    pack_b(tb, K, N, B, ldb, bp.data());
    constexpr int64_t kTile = 16 * kPackMR;
    parallel_for(0, M, kTile, [&](int64_t m0, int64_t m1) {
      thread_local std::vector<float> ap;
      ap.resize(std::max(ap.size(), packed_a_floats(m1 - m0, K)));
      pack_a(ta, m1 - m0, K, ta == Trans::kNo ? A + m0 * lda : A + m0, lda, ap.data());
      gemm_packed(m1 - m0, N, K, ap.data(), bp.data(), C + m0 * ldc, ldc, nullptr, acc);
    });
  }
  return true;
}
}  // namespace

template <class T>
void gemm(Trans ta, Trans tb, int64_t M, int64_t N, int64_t K, T alpha, const T* A, int64_t lda,
          const T* B, int64_t ldb, T beta, T* C, int64_t ldc) {
  if constexpr (std::is_same_v<T, float>) {
    if (alpha == 1.f && gemm_packed_parallel(ta, tb, M, N, K, A, lda, B, ldb, beta, C, ldc)) return;
  }
  // Tile the larger output dimension; tiles of >= 256 columns keep Eigen's kernel efficient.
  constexpr int64_t kTile = 512;
  if (N >= M && N > kTile) {
    parallel_for(0, N, kTile, [&](int64_t n0, int64_t n1) {
      const T* b = tb == Trans::kNo ? B + n0 : B + n0 * ldb;
      gemm_serial(ta, tb, M, n1 - n0, K, alpha, A, lda, b, ldb, beta, C + n0, ldc);
    });
  } else if (M > 64) {
    int64_t tile = std::max<int64_t>(32, std::min<int64_t>(kTile, (M + 7) / 8));
    parallel_for(0, M, tile, [&](int64_t m0, int64_t m1) {
      const T* a = ta == Trans::kNo ? A + m0 * lda : A + m0;
      gemm_serial(ta, tb, m1 - m0, N, K, alpha, a, lda, B, ldb, beta, C + m0 * ldc, ldc);
    });
  } else {
    gemm_serial(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc);
  }
}

template void gemm_serial<float>(Trans, Trans, int64_t, int64_t, int64_t, float, const float*,
                                 int64_t, const float*, int64_t, float, float*, int64_t);
template void gemm_serial<double>(Trans, Trans, int64_t, int64_t, int64_t, double, const double*,
                                  int64_t, const double*, int64_t, double, double*, int64_t);
template void gemm<float>(Trans, Trans, int64_t, int64_t, int64_t, float, const float*, int64_t,
                          const float*, int64_t, float, float*, int64_t);
template void gemm<double>(Trans, Trans, int64_t, int64_t, int64_t, double, const double*, int64_t,
                           const double*, int64_t, double, double*, int64_t);

}  // namespace evn
