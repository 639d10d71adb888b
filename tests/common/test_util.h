#pragma once
// Shared helpers for the test suites: random tensors and the tolerance check of STYLE.md habit 1.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "core/rng.h"
#include "core/tensor.h"

namespace evn::test {

// Path of a file in ../shared/data/<sub>/ (EVN_SHARED_DIR overrides ../shared), or "" when absent:
// tests that need it skip with a message.
inline std::string shared_data(const std::string& sub, const std::string& name) {
  const char* d = std::getenv("EVN_SHARED_DIR");
  const std::string p = std::string(d ? d : "../shared") + "/data/" + sub + "/" + name;
  return std::filesystem::exists(p) ? p : "";
}

template <class T>
TensorT<T> random_tensor(const Shape& s, Rng& rng, double lo = -1, double hi = 1) {
  TensorT<T> t = TensorT<T>::empty(s);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = static_cast<T>(rng.uniform(lo, hi));
  return t;
}

// |got - want| <= max(abs, rel * |want|) everywhere; the failure names the index, values, shape.
template <class A, class B>
::testing::AssertionResult all_close(const TensorT<A>& got, const TensorT<B>& want, double abs_tol,
                                     double rel_tol) {
  if (got.shape() != want.shape())
    return ::testing::AssertionFailure() << "shape " << shape_str(got.shape()) << " vs " << shape_str(want.shape());
  for (int64_t i = 0; i < got.numel(); ++i) {
    const double g = static_cast<double>(got[i]), w = static_cast<double>(want[i]);
    if (!(std::abs(g - w) <= std::max(abs_tol, rel_tol * std::abs(w))))
      return ::testing::AssertionFailure() << "index " << i << " of " << shape_str(got.shape()) << ": got " << g
                                           << ", want " << w << " (diff " << std::abs(g - w) << ")";
  }
  return ::testing::AssertionSuccess();
}

// y[m][r][c] = b[m] + sum w[m][k][kh][kw] x[k][r + kh - 1][c + kw - 1] (3x3, zero padding), in
// double: x [C, H, W], w [M, C, 3, 3], b [M]; y [M, H, W] flattened.
inline std::vector<double> conv3x3_exact(const Tensor& x, const Tensor& w, const Tensor& b, int64_t M, int64_t C,
                                         int64_t H, int64_t W) {
  std::vector<double> y(static_cast<size_t>(M * H * W));
  for (int64_t m = 0; m < M; ++m)
    for (int64_t r = 0; r < H; ++r)
      for (int64_t c = 0; c < W; ++c) {
        double s = b[m];
        for (int64_t k = 0; k < C; ++k)
          for (int kh = 0; kh < 3; ++kh)
            for (int kw = 0; kw < 3; ++kw) {
              const int64_t rr = r + kh - 1, cc = c + kw - 1;
              if (rr >= 0 && rr < H && cc >= 0 && cc < W)
                s += static_cast<double>(w[((m * C + k) * 3 + kh) * 3 + kw]) * x[(k * H + rr) * W + cc];
            }
        y[static_cast<size_t>((m * H + r) * W + c)] = s;
      }
  return y;
}

template <class T>
double dot(const TensorT<T>& a, const TensorT<T>& b) {
  double s = 0;
  for (int64_t i = 0; i < a.numel(); ++i) s += static_cast<double>(a[i]) * b[i];
  return s;
}

}  // namespace evn::test
