// Winograd F(2x2, 3x3): the AVX-512 kernel equals its scalar statement bit for bit over shapes that
// hit every edge (odd sizes, 16-tile groups split by rows and 48-column panels, M not a multiple of
// the register tile, C = 1), and both stay within a derived rounding bound of the exact convolution.
#include <gtest/gtest.h>

#include <cmath>

#include "core/conv_inference.h"
#include "core/parallel.h"
#include "core/reference/reference.h"
#include "core/winograd.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {
using test::random_tensor;

struct Case {
  int64_t M, C, H, W;
};

// Sizes with odd dimensions, a single row or column, rows narrower than a 16-tile group, chunks
// spanning tile rows, groups crossing a 48-column panel, and several chunks per image.
const Case kCases[] = {{8, 1, 1, 1},   {13, 3, 5, 7},    {16, 8, 2, 64},  {9, 16, 33, 44},  {64, 64, 24, 100},
                       {24, 5, 97, 3}, {17, 32, 40, 75}, {8, 7, 1, 200},  {72, 40, 31, 33}, {256, 128, 10, 14}};

TEST(Winograd, KernelEqualsItsScalarStatementBitForBit) {
  for (const Case& k : kCases)
    for (int variant = 0; variant < 3; ++variant) {
      Rng rng(static_cast<uint64_t>(k.M * 131 + k.C * 7 + k.H * 3 + k.W + variant));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng, -0.3, 0.3);
      const Tensor b = random_tensor<float>({k.M}, rng), s = random_tensor<float>({k.M}, rng, 0.5, 2), t = random_tensor<float>({k.M}, rng);
      OutputStage ep;  // variant 0: none; 1: bias + ReLU; 2: bias + ReLU + affine
      if (variant >= 1) ep.bias = b.data(), ep.relu = true;
      if (variant == 2) ep.scale = s.data(), ep.shift = t.data();
      const WinogradWeights u = winograd_weights(w.data(), k.M, k.C);
      Tensor fast = Tensor::full({k.M, k.H, k.W}, NAN), ref = Tensor::full({k.M, k.H, k.W}, NAN);
      winograd_conv3x3(u, x.data(), k.H, k.W, ep, fast.data());
      winograd_conv3x3_reference(u, x.data(), k.H, k.W, ep, ref.data());
      for (int64_t i = 0; i < ref.numel(); ++i)
        ASSERT_EQ(fast[i], ref[i]) << "M " << k.M << " C " << k.C << " " << k.H << "x" << k.W << " variant " << variant
                                   << " index " << i;
    }
}

TEST(Winograd, SameBitsAtEveryThreadCount) {
  Rng rng(5);
  const Tensor x = random_tensor<float>({32, 50, 70}, rng), w = random_tensor<float>({48, 32, 3, 3}, rng);
  const WinogradWeights u = winograd_weights(w.data(), 48, 32);
  Tensor a({48, 50, 70}), b({48, 50, 70});
  const int before = num_threads();
  set_num_threads(1);
  winograd_conv3x3(u, x.data(), 50, 70, {}, a.data());
  set_num_threads(2);
  winograd_conv3x3(u, x.data(), 50, 70, {}, b.data());
  set_num_threads(before);
  for (int64_t i = 0; i < a.numel(); ++i) ASSERT_EQ(a[i], b[i]) << i;
}

// Rounding bound. Every output is a signed sum of products u_xi * v_xi: v = B^T d B (2 levels of
// additions), u = G g G^T rounded once from double, the sum over c one fma chain (C roundings), and
// Y = A^T q A (2 + 2 levels). So each elementary term carries at most C + 7 roundings and
//   |y - y_exact| <= gamma_{C+7} * sum_c sum_xi |A_a,i A_b,j| |u_xi| (|B^T| |d| |B|)_xi,
// gamma_n = n u / (1 - n u), u = 2^-24 (Higham, Accuracy and Stability, 3.1). The test computes the
// right-hand side per output in double and checks the kernel (no epilogue) against the direct
// convolution in double. A wrong transform errs by O(|y|), far above it.
TEST(Winograd, WithinTheDerivedBoundOfTheExactConvolution) {
  const double unit = std::ldexp(1.0, -24);
  static const double BT[4][4] = {{1, 0, -1, 0}, {0, 1, 1, 0}, {0, -1, 1, 0}, {0, 1, 0, -1}};
  static const double AT[2][4] = {{1, 1, 1, 0}, {0, 1, -1, -1}};
  for (const Case& k : {Case{16, 64, 18, 22}, Case{9, 128, 9, 13}, Case{64, 17, 20, 20}}) {
    Rng rng(static_cast<uint64_t>(k.C));
    const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng);
    const WinogradWeights u = winograd_weights(w.data(), k.M, k.C);
    Tensor y({k.M, k.H, k.W});
    winograd_conv3x3(u, x.data(), k.H, k.W, {}, y.data());
    TensorT<double> xd({1, k.C, k.H, k.W}), wd({k.M, k.C, 3, 3});
    for (int64_t i = 0; i < x.numel(); ++i) xd[i] = x[i];
    for (int64_t i = 0; i < w.numel(); ++i) wd[i] = w[i];
    const TensorT<double> exact = ref::conv2d<double>(xd, wd, nullptr, 1, 1, 1, 1);
    const double n = static_cast<double>(k.C + 7), gamma = n * unit / (1 - n * unit);
    double worst = 0, largest = 0;
    for (int64_t ty = 0; ty < (k.H + 1) / 2; ++ty)
      for (int64_t tx = 0; tx < (k.W + 1) / 2; ++tx) {
        std::vector<double> vabs(static_cast<size_t>(16 * k.C));  // |B^T| |d| |B| per channel
        for (int64_t c = 0; c < k.C; ++c)
          for (int i = 0; i < 4; ++i)
            for (int j = 0; j < 4; ++j) {
              double s = 0;
              for (int r = 0; r < 4; ++r)
                for (int q = 0; q < 4; ++q) {
                  const int64_t iy = 2 * ty - 1 + r, ix = 2 * tx - 1 + q;
                  if (iy >= 0 && iy < k.H && ix >= 0 && ix < k.W)
                    s += std::abs(BT[i][r] * BT[j][q]) * std::abs(x[(c * k.H + iy) * k.W + ix]);
                }
              vabs[static_cast<size_t>((4 * i + j) * k.C + c)] = s;
            }
        for (int64_t m = 0; m < k.M; ++m)
          for (int a = 0; a < 2; ++a)
            for (int b = 0; b < 2; ++b) {
              const int64_t oy = 2 * ty + a, ox = 2 * tx + b;
              if (oy >= k.H || ox >= k.W) continue;
              double mag = 0;
              for (int xi = 0; xi < 16; ++xi)
                for (int64_t c = 0; c < k.C; ++c)
                  mag += std::abs(AT[a][xi / 4] * AT[b][xi % 4]) * std::abs(u.plain[static_cast<size_t>((xi * k.M + m) * k.C + c)]) *
                         vabs[static_cast<size_t>(xi * k.C + c)];
              const double err = std::abs(y[(m * k.H + oy) * k.W + ox] - exact[(m * k.H + oy) * k.W + ox]);
              ASSERT_LE(err, gamma * mag) << "M " << k.M << " C " << k.C << " output (" << m << ", " << oy << ", " << ox << ")";
              worst = std::max(worst, err / (gamma * mag));
              largest = std::max(largest, err);
            }
      }
    EXPECT_GT(largest, 0.0) << "rounding should be visible: the kernel cannot be exact in fp32";
    std::printf("C %lld: worst error %.3g of the bound, largest absolute %.3g\n", static_cast<long long>(k.C), worst, largest);
  }
}

// The sparse path's premise: any subset of tiles, computed alone, gets the dense values bit for
// bit and nothing else is written.
TEST(Winograd, TileSubsetsEqualTheDenseResult) {
  for (const Case& k : {Case{16, 32, 21, 70}, Case{64, 64, 16, 40}, Case{13, 5, 3, 37}})
    for (double keep : {0.02, 0.3, 1.0}) {
      Rng rng(static_cast<uint64_t>(k.W * 10 + keep * 100));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng);
      const Tensor b = random_tensor<float>({k.M}, rng);
      OutputStage ep;
      ep.bias = b.data();
      ep.relu = true;
      const WinogradWeights u = winograd_weights(w.data(), k.M, k.C);
      Tensor dense({k.M, k.H, k.W}), part = Tensor::full({k.M, k.H, k.W}, NAN);
      winograd_conv3x3(u, x.data(), k.H, k.W, ep, dense.data());
      const int64_t TW = (k.W + 1) / 2, T = ((k.H + 1) / 2) * TW;
      std::vector<int32_t> tiles;
      std::vector<uint8_t> in(static_cast<size_t>(T), 0);
      for (int64_t t = 0; t < T; ++t)
        if (rng.uniform() < keep) tiles.push_back(static_cast<int32_t>(t)), in[static_cast<size_t>(t)] = 1;
      winograd_conv3x3_tiles(u, x.data(), k.H, k.W, tiles, ep, part.data());
      for (int64_t m = 0; m < k.M; ++m)
        for (int64_t oy = 0; oy < k.H; ++oy)
          for (int64_t ox = 0; ox < k.W; ++ox) {
            const int64_t i = (m * k.H + oy) * k.W + ox;
            if (in[static_cast<size_t>((oy / 2) * TW + ox / 2)])
              ASSERT_EQ(part[i], dense[i]) << "keep " << keep << " index " << i;
            else
              ASSERT_TRUE(std::isnan(part[i])) << "an unlisted tile was written at " << i;
          }
    }
}

// The fused 2x2 max-pool (OutputStage::pool2): the kernel, its scalar statement and a tile subset
// each equal the unfused output pooled in the max-pool's order, bit for bit (values and signs), with
// ReLU's ties of zeros and a negative scale after it among the cases; a tile subset writes only its
// listed pooled pixels.
TEST(Winograd, FusedMaxPoolEqualsTheConvThenThePool) {
  for (const Case& k : {Case{16, 32, 22, 70}, Case{64, 64, 16, 40}, Case{13, 5, 2, 38}, Case{8, 40, 4, 34}})
    for (int variant = 0; variant < 3; ++variant) {
      Rng rng(static_cast<uint64_t>(k.M * 17 + k.W + variant));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng);
      const Tensor b = random_tensor<float>({k.M}, rng), s = random_tensor<float>({k.M}, rng, -2, 2), t = random_tensor<float>({k.M}, rng);
      OutputStage ep;
      if (variant >= 1) ep.bias = b.data(), ep.relu = true;
      if (variant == 2) ep.scale = s.data();
      if (variant == 2 && k.M % 2) ep.shift = t.data();
      const WinogradWeights u = winograd_weights(w.data(), k.M, k.C);
      const int64_t h = k.H / 2, wd = k.W / 2;
      Tensor full({k.M, k.H, k.W}), want({k.M, h, wd});
      winograd_conv3x3(u, x.data(), k.H, k.W, ep, full.data());
      for (int64_t m = 0; m < k.M; ++m)
        for (int64_t i = 0; i < h; ++i)
          for (int64_t j = 0; j < wd; ++j) {
            const float* r0 = full.data() + (m * k.H + 2 * i) * k.W + 2 * j;
            want[(m * h + i) * wd + j] = std::max(std::max(r0[0], r0[1]), std::max(r0[k.W], r0[k.W + 1]));
          }
      OutputStage pooled = ep;
      pooled.pool2 = true;
      Tensor fast = Tensor::full({k.M, h, wd}, NAN), ref = Tensor::full({k.M, h, wd}, NAN), part = Tensor::full({k.M, h, wd}, NAN);
      winograd_conv3x3(u, x.data(), k.H, k.W, pooled, fast.data());
      winograd_conv3x3_reference(u, x.data(), k.H, k.W, pooled, ref.data());
      std::vector<int32_t> tiles;
      for (int32_t q = 0; q < h * wd; ++q)
        if (rng.uniform() < 0.3) tiles.push_back(q);
      winograd_conv3x3_tiles(u, x.data(), k.H, k.W, tiles, pooled, part.data());
      int64_t zeros = 0;
      for (int64_t i = 0; i < want.numel(); ++i) {
        zeros += want[i] == 0;
        ASSERT_EQ(std::signbit(fast[i]), std::signbit(want[i])) << "variant " << variant << " index " << i;
        ASSERT_EQ(fast[i], want[i]) << "variant " << variant << " index " << i;
        ASSERT_EQ(ref[i], want[i]) << "variant " << variant << " index " << i;
      }
      for (int64_t m = 0; m < k.M; ++m) {
        std::vector<uint8_t> listed(static_cast<size_t>(h * wd), 0);
        for (int32_t q : tiles) listed[static_cast<size_t>(q)] = 1;
        for (int64_t q = 0; q < h * wd; ++q) {
          const int64_t i = m * h * wd + q;
          if (listed[static_cast<size_t>(q)]) ASSERT_EQ(part[i], want[i]) << "tile " << q;
          else ASSERT_TRUE(std::isnan(part[i])) << "an unlisted tile was written at " << q;
        }
      }
      if (variant == 1) EXPECT_GT(zeros, 0) << "ReLU ties were meant to be tested";
    }
  OutputStage odd;
  odd.pool2 = true;
  Rng rng(2);
  const Tensor w = random_tensor<float>({8, 4, 3, 3}, rng), x = random_tensor<float>({4, 5, 6}, rng);
  Tensor y({8, 3, 3});
  EXPECT_THROW(winograd_conv3x3(winograd_weights(w.data(), 8, 4), x.data(), 5, 6, odd, y.data()), Error);
}

// InferenceConv::forward_rows (SuperPoint's bands): rows [r0, r1) alone equal the dense rows and
// nothing else is written, on the Winograd and the direct path; odd cuts of a Winograd layer are refused.
TEST(Winograd, InferenceConvRowRangesEqualTheDenseRows) {
  Rng rng(9);
  const Tensor x = random_tensor<float>({32, 22, 37}, rng), w = random_tensor<float>({24, 32, 3, 3}, rng), b = random_tensor<float>({24}, rng);
  ConvEpilogue ep;
  ep.relu = true;
  for (bool wino : {true, false}) {
    InferenceConv cv(w, b, ep);
    cv.set_winograd(wino);
    EXPECT_EQ(cv.uses_winograd(), wino && winograd_available());
    Tensor dense({24, 22, 37});
    cv.forward(x.data(), 22, 37, dense.data());
    for (auto [r0, r1] : {std::pair<int64_t, int64_t>{0, 22}, {2, 8}, {4, 22}, {0, 2}, {10, 10}}) {
      Tensor part = Tensor::full({24, 22, 37}, NAN);
      cv.forward_rows(x.data(), 22, 37, r0, r1, part.data());
      for (int64_t m = 0; m < 24; ++m)
        for (int64_t r = 0; r < 22; ++r)
          for (int64_t c = 0; c < 37; ++c) {
            const int64_t i = (m * 22 + r) * 37 + c;
            if (r >= r0 && r < r1) {
              ASSERT_EQ(part[i], dense[i]) << wino << " rows " << r0 << ".." << r1 << " at " << i;
            } else {
              ASSERT_TRUE(std::isnan(part[i])) << "row " << r << " written for rows " << r0 << ".." << r1;
            }
          }
    }
    if (cv.uses_winograd()) {
      EXPECT_THROW(cv.forward_rows(x.data(), 22, 37, 1, 4, dense.data()), Error);
    }
    EXPECT_THROW(cv.forward_rows(x.data(), 22, 37, 4, 23, dense.data()), Error);
  }
}

// A layer built for one precision packs only that precision's weights; switching later packs the
// other's on demand: either way each precision's output is the same bits.
TEST(Winograd, InferenceConvPrecisionAtConstructionEqualsSwitchingLater) {
  Rng rng(10);
  const Tensor x = random_tensor<float>({32, 12, 20}, rng), w = random_tensor<float>({16, 32, 3, 3}, rng), b = random_tensor<float>({16}, rng);
  ConvEpilogue ep;
  ep.relu = true;
  for (Precision p : {Precision::kFp32, Precision::kBf16}) {
    InferenceConv direct(w, b, ep, p), other(w, b, ep, p == Precision::kFp32 ? Precision::kBf16 : Precision::kFp32);
    other.set_precision(p);
    EXPECT_EQ(other.uses_winograd(), direct.uses_winograd());
    Tensor y0({16, 12, 20}), y1({16, 12, 20});
    direct.forward(x.data(), 12, 20, y0.data());
    other.forward(x.data(), 12, 20, y1.data());
    for (int64_t i = 0; i < y0.numel(); ++i) ASSERT_EQ(y0[i], y1[i]) << precision_name(p) << " at " << i;
  }
}

TEST(Winograd, RejectsUnpreparedWeights) {
  WinogradWeights u;
  float x = 0, y = 0;
  EXPECT_THROW(winograd_conv3x3(u, &x, 1, 1, {}, &y), Error);
  EXPECT_THROW(winograd_weights(&x, 0, 3), Error);
  Tensor w({4, 2, 3, 3});
  const WinogradWeights v = winograd_weights(w.data(), 4, 2);
  Tensor img({2, 4, 4}), out({4, 4, 4});
  EXPECT_THROW(winograd_conv3x3_tiles(v, img.data(), 4, 4, {1, 0}, {}, out.data()), Error);  // not ascending
  EXPECT_THROW(winograd_conv3x3_tiles(v, img.data(), 4, 4, {4}, {}, out.data()), Error);     // 2x2 tiles only
}

}  // namespace
}  // namespace evn
