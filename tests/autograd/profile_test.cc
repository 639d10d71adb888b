// The op profiler (autograd/profile.h): one row per op instance of a step, in recording order,
// summed over steps, with forward and backward times that add up to no more than the wall time.
#include <gtest/gtest.h>

#include <chrono>

#include "autograd/ops.h"
#include "autograd/profile.h"

namespace evn::ag {
namespace {

TEST(OpProfile, RowsFollowTheOpsOfAStep) {
  reset_op_profile();
  set_op_profiling(true);
  const auto t0 = std::chrono::steady_clock::now();
  for (int step = 0; step < 3; ++step) {
    op_profile_mark();
    Var a(Tensor::full({2, 3}, 1.5f), true), b(Tensor::full({2, 3}, 2.f), true);
    Var m = mul(a, b);        // row 0, [2,3]
    Var s = sum(relu(m));     // rows 1 ([2,3]) and 2 ([1])
    s.backward();
    EXPECT_FLOAT_EQ(a.grad()[0], 2.f);
  }
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  set_op_profiling(false);
  const std::vector<OpProfileRow> rows = op_profile();
  ASSERT_EQ(rows.size(), 3u);
  EXPECT_EQ(rows[0].op, "mul");
  EXPECT_EQ(rows[0].shape, (Shape{2, 3}));
  EXPECT_EQ(rows[1].op, "relu");
  EXPECT_EQ(rows[2].op, "sum");
  double total = 0;
  for (const auto& r : rows) {
    EXPECT_EQ(r.calls, 3);
    EXPECT_GE(r.forward_s, 0);
    EXPECT_GE(r.backward_s, 0);
    total += r.forward_s + r.backward_s;
  }
  EXPECT_LE(total, wall);
  // Off: nothing more is recorded.
  Var c(Tensor::full({1}, 1.f), true);
  Var d = mul(c, c);
  EXPECT_EQ(op_profile().size(), 3u);
  EXPECT_EQ(op_profile()[0].calls, 3);
  reset_op_profile();
  EXPECT_TRUE(op_profile().empty());
}

}  // namespace
}  // namespace evn::ag
