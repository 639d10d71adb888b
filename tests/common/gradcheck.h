#pragma once
// Finite-difference gradient check in double (central differences), shared by the autograd and
// the loss tests.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <vector>

#include "autograd/ops.h"
#include "tests/common/test_util.h"

namespace evn::test {

using ag::VarD;

// Loss = sum(f(inputs) * R) for a fixed random R, so every output element is checked.
inline ::testing::AssertionResult gradcheck(const std::function<VarD(std::vector<VarD>&)>& f, std::vector<TensorD> xs,
                                     double tol = 1e-6, int max_checks = 60) {
  Rng rng(99);
  std::vector<VarD> in;
  for (auto& x : xs) in.emplace_back(x, true);
  TensorD R;
  {
    std::vector<VarD> probe;
    for (auto& x : xs) probe.emplace_back(x.clone(), false);
    R = random_tensor<double>(f(probe).shape(), rng);
  }
  auto loss_of = [&](std::vector<VarD>& v) { return ag::sum(ag::mul(f(v), ag::constant(R))); };
  VarD L = loss_of(in);
  L.backward();
  for (size_t k = 0; k < xs.size(); ++k) {
    const TensorD& g = in[k].grad();
    if (!g.defined()) return ::testing::AssertionFailure() << "input " << k << " got no gradient";
    const int64_t n = xs[k].numel(), stride = std::max<int64_t>(1, n / max_checks);
    for (int64_t i = 0; i < n; i += stride) {
      const double h = 1e-6, x0 = xs[k][i];
      auto eval = [&](double v) {
        std::vector<VarD> c;
        for (auto& x : xs) c.emplace_back(x.clone(), false);
        c[k].value()[i] = v;
        return loss_of(c).value()[0];
      };
      const double num = (eval(x0 + h) - eval(x0 - h)) / (2 * h);
      if (std::abs(num - g[i]) > tol * std::max(1.0, std::abs(num)))
        return ::testing::AssertionFailure() << "input " << k << " element " << i << ": analytic " << g[i]
                                             << " numeric " << num;
    }
  }
  return ::testing::AssertionSuccess();
}

}  // namespace evn::test
