// Gradchecks in double (central differences) for every differentiable op, plus tape semantics.
#include <gtest/gtest.h>

#include <functional>

#include "autograd/ops.h"
#include "core/gemm_packed_bf16.h"
#include "core/precision.h"
#include "tests/common/gradcheck.h"
#include "tests/common/test_util.h"

namespace evn::ag {
namespace {
using test::random_tensor;

using test::gradcheck;

Rng g_rng(2024);
TensorD R(const Shape& s, double lo = -1, double hi = 1) { return random_tensor<double>(s, g_rng, lo, hi); }
// Values kept away from 0 so ReLU / max-pool kinks are not straddled by the finite difference.
TensorD away_from_zero(const Shape& s) {
  TensorD t = R(s);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = (t[i] >= 0 ? 0.1 : -0.1) + t[i];
  return t;
}

TEST(Gradcheck, Conv2d) {
  for (auto [K, S, P] : std::vector<std::tuple<int64_t, int64_t, int64_t>>{{3, 1, 1}, {1, 1, 0}, {3, 2, 1}, {2, 1, 0}}) {
    EXPECT_TRUE(gradcheck([&](auto& v) { return conv2d(v[0], v[1], v[2], Conv2dParams{S, S, P, P}); },
                          {R({2, 3, 5, 6}), R({4, 3, K, K}), R({4})}))
        << "K=" << K << " S=" << S;
  }
}
TEST(Gradcheck, Relu) { EXPECT_TRUE(gradcheck([](auto& v) { return relu(v[0]); }, {away_from_zero({2, 3, 4})})); }
TEST(Gradcheck, BatchNormTrainAndEval) {
  TensorD rm = R({3}), rv = R({3}, 0.5, 2);
  EXPECT_TRUE(gradcheck([&](auto& v) {
    TensorD m = rm.clone(), s = rv.clone();
    return batchnorm2d(v[0], v[1], v[2], &m, &s, true, BatchNormParams{});
  }, {R({2, 3, 3, 4}), R({3}), R({3})}, 1e-5));
  EXPECT_TRUE(gradcheck([&](auto& v) {
    TensorD m = rm.clone(), s = rv.clone();
    return batchnorm2d(v[0], v[1], v[2], &m, &s, false, BatchNormParams{});
  }, {R({2, 3, 3, 4}), R({3}), R({3})}));
}
TEST(Gradcheck, MaxPool) {
  // Distinct values: no ties inside a window.
  TensorD x({1, 2, 4, 6});
  for (int64_t i = 0; i < x.numel(); ++i) x[i] = std::sin(1.7 * i) * 3;
  EXPECT_TRUE(gradcheck([](auto& v) { return maxpool2x2(v[0]); }, {x}));
}
TEST(Gradcheck, SoftmaxAndLogSoftmax) {
  EXPECT_TRUE(gradcheck([](auto& v) { return softmax_channels(v[0]); }, {R({2, 5, 2, 3})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return log_softmax_channels(v[0]); }, {R({2, 65, 1, 2})}));
}
TEST(Gradcheck, DepthToSpace) {
  EXPECT_TRUE(gradcheck([](auto& v) { return depth_to_space(v[0], 2); }, {R({2, 8, 2, 3})}));
}
TEST(Gradcheck, L2Normalize) {
  EXPECT_TRUE(gradcheck([](auto& v) { return l2_normalize_channels(v[0]); }, {R({2, 7, 2, 3})}));
}
TEST(Gradcheck, BilinearAndGather) {
  TensorD pts({5, 2});
  const double p[] = {0.3, 0.2, 2.7, 1.1, -0.5, 0.5, 3.2, 2.9, 1.0, 1.0};
  for (int i = 0; i < 10; ++i) pts[i] = p[i];
  EXPECT_TRUE(gradcheck([&](auto& v) { return bilinear_sample(v[0], pts); }, {R({3, 3, 4})}));
  EXPECT_TRUE(gradcheck([&](auto& v) { return gather_pixels(v[0], {{0, 0}, {3, 2}, {3, 2}, {1, 1}}); }, {R({3, 3, 4})}));
}
TEST(Gradcheck, Pad) {
  for (PadMode m : {PadMode::kReplicate, PadMode::kZero})
    EXPECT_TRUE(gradcheck([&](auto& v) { return pad2d(v[0], Padding{1, 2, 0, 3}, m); }, {R({1, 2, 3, 3})}));
}
TEST(Gradcheck, BroadcastArithmetic) {
  const std::vector<std::pair<Shape, Shape>> shapes = {
      {{2, 3, 4, 5}, {2, 3, 4, 5}}, {{2, 3, 4, 5}, {1, 3, 1, 1}}, {{2, 3, 4, 5}, {2, 1, 4, 5}},
      {{1, 3, 1, 5}, {2, 1, 4, 1}}, {{2, 3, 4, 5}, {2, 3, 1, 1}}};
  for (const auto& [a, b] : shapes) {
    EXPECT_TRUE(gradcheck([](auto& v) { return add(v[0], v[1]); }, {R(a), R(b)}));
    EXPECT_TRUE(gradcheck([](auto& v) { return sub(v[0], v[1]); }, {R(a), R(b)}));
    EXPECT_TRUE(gradcheck([](auto& v) { return mul(v[0], v[1]); }, {R(a), R(b)}));
    EXPECT_TRUE(gradcheck([](auto& v) { return div(v[0], v[1]); }, {R(a), R(b, 0.5, 2)}));
  }
  EXPECT_THROW(add(VarD(TensorD({2, 3})), VarD(TensorD({3, 2}))), Error);
}
TEST(Gradcheck, UnaryAndReductions) {
  EXPECT_TRUE(gradcheck([](auto& v) { return scale(v[0], 2.5); }, {R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return add_scalar(v[0], 2.5); }, {R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return square(v[0]); }, {R({3, 4})}));
  // |x| on both sides of 0 (finite differences need the kink out of reach): sign(x) as the slope.
  EXPECT_TRUE(gradcheck([](auto& v) { return mul(abs(v[0]), v[1]); }, {R({3, 4}, 0.2, 2), R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return mul(abs(scale(v[0], -1.0)), v[1]); }, {R({3, 4}, 0.2, 2), R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return exp(v[0]); }, {R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return log(v[0]); }, {R({3, 4}, 0.5, 3)}));
  EXPECT_TRUE(gradcheck([](auto& v) { return sum(v[0]); }, {R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return mean(v[0]); }, {R({3, 4})}));
  for (int64_t d = 0; d < 4; ++d)
    EXPECT_TRUE(gradcheck([d](auto& v) { return sum_dim(v[0], d); }, {R({2, 3, 4, 2})}));
  TensorD mask({2, 1, 3, 3});
  for (int64_t i = 0; i < mask.numel(); ++i) mask[i] = i % 3 == 0;
  EXPECT_TRUE(gradcheck([&](auto& v) { return masked_sum(v[0], mask); }, {R({2, 4, 3, 3})}));
  EXPECT_TRUE(gradcheck([&](auto& v) { return masked_mean(v[0], mask); }, {R({2, 4, 3, 3})}));
  // A mask of a's own shape (weights, not only 0/1) takes the one-op path: the same value as the
  // product summed, and the same gradient.
  TensorD weights({2, 4, 3, 5});
  for (int64_t i = 0; i < weights.numel(); ++i) weights[i] = (i % 7) * 0.25 - 0.5;
  EXPECT_TRUE(gradcheck([&](auto& v) { return masked_sum(v[0], weights); }, {R({2, 4, 3, 5})}));
  {
    VarD a(TensorD::full({2, 4, 3, 5}, 1.5), true);
    double want = 0;
    for (int64_t i = 0; i < weights.numel(); ++i) want += 1.5 * weights[i];
    VarD s = masked_sum(a, weights);
    EXPECT_NEAR(s.value()[0], want, 1e-12);
    s.backward();
    for (int64_t i = 0; i < weights.numel(); ++i) ASSERT_EQ(a.grad()[i], weights[i]) << i;
  }
  // masked_mean divides by the mask count broadcast over the channels: 4 channels x 6 cells.
  VarD x(TensorD::full({2, 4, 3, 3}, 3.0));
  EXPECT_DOUBLE_EQ(masked_mean(x, mask).value()[0], 3.0);
  EXPECT_THROW(log(VarD(TensorD({2}))), Error);
}
TEST(Gradcheck, Structure) {
  EXPECT_TRUE(gradcheck([](auto& v) { return concat_channels<double>({v[0], v[1], v[2]}); },
                        {R({2, 1, 2, 3}), R({2, 4, 2, 3}), R({2, 2, 2, 3})}));
  for (int64_t d = 0; d < 3; ++d)
    EXPECT_TRUE(gradcheck([d](auto& v) { return slice(v[0], d, 1, 3); }, {R({3, 4, 5})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return reshape(v[0], {6, 2}); }, {R({3, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return matmul(v[0], v[1]); }, {R({3, 5}), R({5, 4})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return matmul(v[0], v[1], true); }, {R({3, 5}), R({4, 5})}));
  EXPECT_TRUE(gradcheck([](auto& v) { return matmul_tn(v[0], v[1]); }, {R({5, 3}), R({5, 4})}));
}
TEST(Ops, MatmulTnIsATransposedTimesB) {
  Rng rng(3);
  TensorT<double> a({4, 3}), b({4, 2});
  for (int64_t i = 0; i < a.numel(); ++i) a[i] = rng.normal();
  for (int64_t i = 0; i < b.numel(); ++i) b[i] = rng.normal();
  const auto y = matmul_tn(VarT<double>(a), VarT<double>(b)).value();
  ASSERT_EQ(y.shape(), (Shape{3, 2}));
  for (int m = 0; m < 3; ++m)
    for (int n = 0; n < 2; ++n) {
      double r = 0;
      for (int k = 0; k < 4; ++k) r += a[k * 3 + m] * b[k * 2 + n];
      EXPECT_NEAR(y[m * 2 + n], r, 1e-12);
    }
}

TEST(Gradcheck, ComposedLossThroughTheLayerStack) {
  // conv -> relu -> BN -> pool -> conv(1x1) -> log-softmax, the event-branch pattern in miniature.
  TensorD rm({4}), rv = TensorD::full({4}, 1.0);
  EXPECT_TRUE(gradcheck([&](auto& v) {
    TensorD m = rm.clone(), s = rv.clone();
    VarD h = batchnorm2d(relu(conv2d(v[0], v[1], v[2], Conv2dParams::same3x3())), v[3], v[4], &m, &s, true, {});
    return log_softmax_channels(conv2d(maxpool2x2(h), v[5], VarD(), Conv2dParams{}));
  }, {R({2, 3, 4, 4}), R({4, 3, 3, 3}), R({4}), R({4}), R({4}), R({5, 4, 1, 1})}, 1e-5));
}

TEST(Tape, GradientsAccumulateAcrossBackwardCalls) {
  VarD x(TensorD::full({3}, 2.0), true);
  sum(square(x)).backward();
  sum(scale(x, 3.0)).backward();
  for (int i = 0; i < 3; ++i) EXPECT_DOUBLE_EQ(x.grad()[i], 4.0 + 3.0);
  x.zero_grad();
  EXPECT_FALSE(x.grad().defined());
}
TEST(Tape, SharedSubexpressionGetsBothPaths) {
  VarD x(TensorD::full({1}, 3.0), true);
  VarD y = square(x);
  mul(y, y).backward();  // d(x^4)/dx = 4 x^3
  EXPECT_DOUBLE_EQ(x.grad()[0], 108.0);
}
TEST(Tape, NoGradGuardRecordsNothing) {
  VarD x(TensorD::full({2}, 1.0), true);
  {
    NoGradGuard g;
    VarD y = square(x);
    EXPECT_FALSE(y.requires_grad());
    EXPECT_TRUE(y.node()->parents.empty());
  }
  EXPECT_TRUE(square(x).requires_grad());
}
TEST(Tape, GraphIsFreedAfterBackward) {
  VarD x(TensorD::full({2}, 1.0), true);
  VarD y = exp(x);
  VarD L = sum(y);
  L.backward();
  EXPECT_TRUE(y.node()->parents.empty());
  EXPECT_FALSE(static_cast<bool>(y.node()->backward));
  EXPECT_THROW(L.backward(), Error);  // a second pass over a freed graph is an error, not zeros
}
TEST(Tape, OpWithoutBackwardThrowsNamingIt) {
  VarD x(TensorD::full({2}, 1.0), true);
  VarD y = record<double>("my_forward_only_op", x.value().clone(), {x}, nullptr);
  try {
    sum(y).backward();
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("op 'my_forward_only_op' has no backward"), std::string::npos) << e.what();
  }
}
TEST(Tape, BackwardNeedsAScalar) {
  VarD x(TensorD::full({2}, 1.0), true);
  EXPECT_THROW(square(x).backward(), Error);
}

}  // namespace
}  // namespace evn::ag

namespace evn::ag {
namespace {
TEST(Gradcheck, FusedConvReluBatchNorm) {
  // Biases pushed positive so most ReLU inputs sit away from the kink; with and without bias.
  for (bool with_b : {true, false}) {
    TensorD rm = R({4}), rv = R({4}, 0.5, 2);
    std::vector<TensorD> in{R({2, 3, 5, 6}), R({4, 3, 3, 3}), R({4}, 0.5, 1.5), R({4})};
    if (with_b) in.push_back(R({4}, 0.3, 0.6));
    EXPECT_TRUE(gradcheck([&](auto& v) {
      TensorD m = rm.clone(), s = rv.clone();
      return conv_relu_bn_train(v[0], v[1], with_b ? v[4] : VarD(), v[2], v[3], &m, &s, Conv2dParams::same3x3(),
                                BatchNormParams{});
    }, in, 1e-5)) << "bias " << with_b;
  }
}

TEST(FusedConvReluBatchNorm, EqualsTheThreeOpsInValuesGradientsAndRunningStats) {
  Rng rng(7);
  const Tensor x0 = test::random_tensor<float>({2, 5, 9, 11}, rng), w0 = test::random_tensor<float>({6, 5, 3, 3}, rng);
  const Tensor b0 = test::random_tensor<float>({6}, rng), g0 = test::random_tensor<float>({6}, rng, 0.5, 1.5);
  const Tensor be0 = test::random_tensor<float>({6}, rng), R0 = test::random_tensor<float>({2, 6, 9, 11}, rng);
  struct Out {
    Tensor y, dx, dw, db, dg, dbe, rm, rv;
  };
  auto run = [&](bool fused) {
    Var x(x0.clone(), true), w(w0.clone(), true), b(b0.clone(), true), g(g0.clone(), true), be(be0.clone(), true);
    Tensor rm({6}), rv = Tensor::full({6}, 1.f);
    Var y = fused ? conv_relu_bn_train(x, w, b, g, be, &rm, &rv, Conv2dParams::same3x3(), BatchNormParams{})
                  : batchnorm2d(relu(conv2d(x, w, b, Conv2dParams::same3x3())), g, be, &rm, &rv, true, BatchNormParams{});
    Out o{y.value().clone(), {}, {}, {}, {}, {}, rm, rv};
    sum(mul(y, constant(R0))).backward();
    o.dx = x.grad(), o.dw = w.grad(), o.db = b.grad(), o.dg = g.grad(), o.dbe = be.grad();
    o.rm = rm, o.rv = rv;
    return o;
  };
  const Out a = run(false), f = run(true);
  EXPECT_TRUE(test::all_close(f.y, a.y, 0, 0));  // same kernels, same order: bit for bit
  EXPECT_TRUE(test::all_close(f.rm, a.rm, 0, 0));
  EXPECT_TRUE(test::all_close(f.rv, a.rv, 0, 0));
  EXPECT_TRUE(test::all_close(f.dx, a.dx, 1e-5, 1e-5));
  EXPECT_TRUE(test::all_close(f.dw, a.dw, 1e-5, 1e-5));
  EXPECT_TRUE(test::all_close(f.db, a.db, 1e-5, 1e-5));
  EXPECT_TRUE(test::all_close(f.dg, a.dg, 1e-5, 1e-5));
  EXPECT_TRUE(test::all_close(f.dbe, a.dbe, 1e-5, 1e-5));
}

// The pooled fused block against conv2d -> relu -> batchnorm2d -> maxpool2x2 (odd sizes), and a
// chain of two fused blocks, whose second reads the first's compact output, against the six ops.
// Sets the activation memory for a scope.
struct MemoryMode {
  explicit MemoryMode(ActivationMemory m) { set_activation_memory(m); }
  ~MemoryMode() { set_activation_memory(ActivationMemory::kFast); }
};

TEST(FusedConvReluBatchNorm, PooledAndChainedEqualTheSeparateOps) {
  for (ActivationMemory mode : {ActivationMemory::kFast, ActivationMemory::kLean}) {
  MemoryMode guard(mode);
  const bool lean = mode == ActivationMemory::kLean;
  Rng rng(17);
  const Tensor x0 = test::random_tensor<float>({3, 4, 11, 9}, rng);
  const Tensor w1 = test::random_tensor<float>({5, 4, 3, 3}, rng), w2 = test::random_tensor<float>({6, 5, 3, 3}, rng);
  const Tensor b1 = test::random_tensor<float>({5}, rng), b2 = test::random_tensor<float>({6}, rng);
  const Tensor g1 = test::random_tensor<float>({5}, rng, 0.5, 1.5), g2 = test::random_tensor<float>({6}, rng, 0.5, 1.5);
  const Tensor be1 = test::random_tensor<float>({5}, rng), be2 = test::random_tensor<float>({6}, rng);
  const Tensor R0 = test::random_tensor<float>({3, 6, 5, 4}, rng);
  struct Out {
    Tensor y, dx, dw1, dw2, db2, dg1, rm2, rv2;
    bool compact = false;
  };
  auto run = [&](bool fused) {
    Var x(x0.clone(), true), vw1(w1.clone(), true), vw2(w2.clone(), true), vb1(b1.clone(), true),
        vb2(b2.clone(), true), vg1(g1.clone(), true), vg2(g2.clone(), true), vbe1(be1.clone(), true),
        vbe2(be2.clone(), true);
    Tensor rm1({5}), rv1 = Tensor::full({5}, 1.f), rm2({6}), rv2 = Tensor::full({6}, 1.f);
    const Conv2dParams p = Conv2dParams::same3x3();
    Out o;
    Var y;
    if (fused) {
      Var h = conv_relu_bn_train(x, vw1, vb1, vg1, vbe1, &rm1, &rv1, p, BatchNormParams{});
      o.compact = h.affine() != nullptr && !h.node()->value.defined() && h.shape() == Shape{3, 5, 11, 9};
      y = conv_relu_bn_pool_train(h, vw2, vb2, vg2, vbe2, &rm2, &rv2, p, BatchNormParams{});
      o.compact = o.compact && !h.node()->value.defined();  // the second block read r, not the value
    } else {
      Var h = batchnorm2d(relu(conv2d(x, vw1, vb1, p)), vg1, vbe1, &rm1, &rv1, true, BatchNormParams{});
      y = maxpool2x2(batchnorm2d(relu(conv2d(h, vw2, vb2, p)), vg2, vbe2, &rm2, &rv2, true, BatchNormParams{}));
    }
    o.y = y.value().clone();
    sum(mul(y, constant(R0))).backward();
    o.dx = x.grad(), o.dw1 = vw1.grad(), o.dw2 = vw2.grad(), o.db2 = vb2.grad(), o.dg1 = vg1.grad();
    o.rm2 = rm2, o.rv2 = rv2;
    return o;
  };
  const Out a = run(false), f = run(true);
  EXPECT_EQ(f.compact, lean) << "lean outputs a compact value, fast a plain one";
  EXPECT_TRUE(test::all_close(f.y, a.y, 0, 0));
  EXPECT_TRUE(test::all_close(f.rm2, a.rm2, 0, 0));
  EXPECT_TRUE(test::all_close(f.rv2, a.rv2, 0, 0));
  // Fast: the same kernels on the same values, so the same bits (the conv bias gradient aside: the
  // fused op sums it in double with BatchNorm's). Lean recomputes its inputs and sums its
  // grad-weight per chunk of images.
  const double tol = lean ? 1e-5 : 0;
  for (auto [got, want] : {std::pair{f.dx, a.dx}, {f.dw1, a.dw1}, {f.dw2, a.dw2}, {f.dg1, a.dg1}})
    EXPECT_TRUE(test::all_close(got, want, tol, tol)) << (lean ? "lean" : "fast");
  EXPECT_TRUE(test::all_close(f.db2, a.db2, 1e-5, 1e-5)) << (lean ? "lean" : "fast");
  }
}

// On the bf16 path a block -> block + pool chain keeps only bf16 r of each block and the pooled
// output after the forward (the input is the caller's leaf), and frees all of it in the backward.
TEST(FusedConvReluBatchNorm, LeanBf16ChainHoldsEachActivationOnceAsBf16) {
  MemoryMode guard(ActivationMemory::kLean);
  Rng rng(18);
  const int64_t N = 2, C = 16, M = 16, H = 128, W = 128;
  Var x(test::random_tensor<float>({N, C, H, W}, rng), true);
  Var w1(test::random_tensor<float>({M, C, 3, 3}, rng, -0.2, 0.2), true), w2(test::random_tensor<float>({M, M, 3, 3}, rng, -0.2, 0.2), true);
  Var g1(Tensor::full({M}, 1.f), true), g2(Tensor::full({M}, 1.f), true), be1(Tensor({M}), true), be2(Tensor({M}), true);
  const Conv2dParams p = Conv2dParams::same3x3();
  Tensor* no = nullptr;  // no running statistics
  const size_t before = tensor_memory_stats().live_bytes;
  Var y;
  {
    Var h = conv_relu_bn_train(x, w1, Var(), g1, be1, no, no, p, BatchNormParams{}, Precision::kBf16);
    y = conv_relu_bn_pool_train(h, w2, Var(), g2, be2, no, no, p, BatchNormParams{}, Precision::kBf16);
  }
  const size_t r_bf16 = N * M * H * W * 2, pooled = N * M * (H / 2) * (W / 2) * 4;  // argmax (128 KiB) is below the cache's size
  if (effective_precision(Precision::kBf16) == Precision::kBf16)
    EXPECT_EQ(tensor_memory_stats().live_bytes - before, 2 * r_bf16 + pooled);
  Var l = sum(y);
  l.backward();
  y = Var();
  l = Var();
  EXPECT_EQ(tensor_memory_stats().live_bytes, before + static_cast<size_t>(N * C * H * W * 4)) << "only x's gradient stays";
  EXPECT_TRUE(x.grad().defined());
}

// A gradient held as bf16 bits (Node::grad16) is widened exactly before another one is added, by
// every accumulate form, and a node holding only grad16 still runs its backward.
TEST(Tape, Bf16GradientIsWidenedBeforeAnotherIsAdded) {
  Node<float> n;
  n.requires_grad = true;
  auto bits = [] {
    TensorT<uint16_t> h = TensorT<uint16_t>::empty({3});
    h[0] = float_to_bf16(1.5f), h[1] = float_to_bf16(-2.25f), h[2] = float_to_bf16(0.f);
    return h;
  };
  n.grad16 = bits();
  accumulate(n, Tensor::from({3}, {0.25f, 1.f, -1.f}));
  EXPECT_FALSE(n.grad16.defined());
  EXPECT_TRUE(test::all_close(n.grad, Tensor::from({3}, {1.75f, -1.25f, -1.f}), 0, 0));
  n.grad = Tensor();
  n.grad16 = bits();
  const Tensor g = Tensor::from({3}, {1.f, 1.f, 1.f});
  accumulate(n, g);
  EXPECT_TRUE(test::all_close(n.grad, Tensor::from({3}, {2.5f, -1.25f, 1.f}), 0, 0));
  n.grad = Tensor();
  n.grad16 = bits();
  accumulate_with(n, Shape{3}, [](Tensor& out) { out.fill(2.f); });
  EXPECT_TRUE(test::all_close(n.grad, Tensor::from({3}, {3.5f, -0.25f, 2.f}), 0, 0));
}

// In lean bf16 a block's output takes the next block's grad-input as bf16 bits. Against the fp32
// chain, the lean chain's gradients are as close as the fast bf16 chain's (which keeps that
// gradient in fp32): one more rounding is noise beside the bf16 operands; a lost or doubled
// gradient term is not.
TEST(FusedConvReluBatchNorm, LeanBf16GradientThroughBf16BitsIsAsCloseAsFast) {
  if (effective_precision(Precision::kBf16) != Precision::kBf16) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(19);
  const int64_t N = 2, C = 16, M = 16, H = 24, W = 32;
  const Tensor x0 = test::random_tensor<float>({N, C, H, W}, rng);
  const Tensor w10 = test::random_tensor<float>({M, C, 3, 3}, rng, -0.2, 0.2), w20 = test::random_tensor<float>({M, M, 3, 3}, rng, -0.2, 0.2);
  const Tensor R0 = test::random_tensor<float>({N, M, H, W}, rng);
  auto run = [&](ActivationMemory mode, Precision prec) {
    MemoryMode guard(mode);
    Var x(x0.clone(), true), w1(w10.clone(), true), w2(w20.clone(), true);
    Var g1(Tensor::full({M}, 1.f), true), g2(Tensor::full({M}, 1.f), true), be1(Tensor({M}), true), be2(Tensor({M}), true);
    Tensor* no = nullptr;
    const Conv2dParams p = Conv2dParams::same3x3();
    Var h = conv_relu_bn_train(x, w1, Var(), g1, be1, no, no, p, BatchNormParams{}, prec);
    Var y = conv_relu_bn_train(h, w2, Var(), g2, be2, no, no, p, BatchNormParams{}, prec);
    sum(mul(y, constant(R0))).backward();
    return std::vector<Tensor>{w1.grad(), g1.grad(), be1.grad(), x.grad(), w2.grad()};
  };
  const std::vector<Tensor> want = run(ActivationMemory::kFast, Precision::kFp32);
  const std::vector<Tensor> lean = run(ActivationMemory::kLean, Precision::kBf16), fast = run(ActivationMemory::kFast, Precision::kBf16);
  auto rms_error = [](const Tensor& a, const Tensor& b) {
    double e = 0, r = 0;
    for (int64_t j = 0; j < a.numel(); ++j) e += (double(a[j]) - b[j]) * (double(a[j]) - b[j]), r += double(b[j]) * b[j];
    return std::sqrt(e / r);
  };
  for (size_t i = 0; i < want.size(); ++i) {
    ASSERT_TRUE(lean[i].defined()) << "gradient " << i << " never arrived";
    const double el = rms_error(lean[i], want[i]), ef = rms_error(fast[i], want[i]);
    EXPECT_LT(el, 2 * ef + 0.01) << "gradient " << i << ": lean " << el << ", fast " << ef;
  }
}

TEST(Tape, IntermediateValuesAreReleasedWithTheirLastHandle) {
  VarD x(R({2, 3}), true);
  VarD h = exp(x);
  Node<double>* hn = h.node();
  VarD y = sum(square(h));
  EXPECT_TRUE(hn->value.defined());
  h = VarD();  // the last handle: the graph keeps the node for backward, not its value
  EXPECT_FALSE(hn->value.defined());
  y.backward();  // square captured what it needs
  for (int64_t i = 0; i < 6; ++i) EXPECT_NEAR(x.grad()[i], 2 * std::exp(2 * x.value()[i]), 1e-12);
  EXPECT_TRUE(x.value().defined());  // leaves keep their values
  VarD c = exp(constant(TensorD::full({2}, 1.0)));  // constants have no graph: nothing to release
  VarD c2 = c;
  c = VarD();
  EXPECT_TRUE(c2.value().defined());
}
}  // namespace
}  // namespace evn::ag
