// Winograd F(4x4, 3x3): the AVX-512 kernel equals its scalar statement bit for bit over shapes that
// hit every edge (sizes not a multiple of 4, 16-tile groups split by rows and 48-column panels,
// row ranges anchored off the image's tile rows), both stay within a derived rounding bound of the
// exact convolution, and a band cut from a larger image gives that image's rows.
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

const Case kCases[] = {{8, 1, 1, 1},   {13, 3, 5, 7},     {16, 8, 4, 64},  {9, 16, 33, 44},  {64, 64, 24, 100},
                       {24, 5, 97, 3}, {17, 32, 40, 75},  {8, 7, 1, 200},  {72, 40, 31, 33}, {64, 64, 9, 258}};

TEST(Winograd4, KernelEqualsItsScalarStatementBitForBit) {
  for (const Case& k : kCases)
    for (int variant = 0; variant < 3; ++variant) {
      Rng rng(static_cast<uint64_t>(k.M * 131 + k.C * 7 + k.H * 3 + k.W + variant));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng, -0.3, 0.3);
      const Tensor b = random_tensor<float>({k.M}, rng), s = random_tensor<float>({k.M}, rng, 0.5, 2), t = random_tensor<float>({k.M}, rng);
      OutputStage ep;  // variant 0: none; 1: bias + ReLU; 2: bias + ReLU + affine
      if (variant >= 1) ep.bias = b.data(), ep.relu = true;
      if (variant == 2) ep.scale = s.data(), ep.shift = t.data();
      const Winograd4Weights u = winograd4_weights(w.data(), k.M, k.C);
      // Whole image, and a range anchored off the multiples of 4 (rows past it stay untouched).
      const int64_t r0 = variant == 1 ? std::min<int64_t>(k.H, 2) : 0, r1 = variant == 2 ? k.H - k.H / 3 : k.H;
      Tensor fast = Tensor::full({k.M, k.H, k.W}, NAN), ref = Tensor::full({k.M, k.H, k.W}, NAN);
      winograd4_conv3x3_rows(u, x.data(), k.H, k.W, r0, r1, ep, fast.data());
      winograd4_conv3x3_rows_reference(u, x.data(), k.H, k.W, r0, r1, ep, ref.data());
      for (int64_t m = 0; m < k.M; ++m)
        for (int64_t r = 0; r < k.H; ++r)
          for (int64_t c = 0; c < k.W; ++c) {
            const int64_t i = (m * k.H + r) * k.W + c;
            if (r < r0 || r >= r1) {
              ASSERT_TRUE(std::isnan(fast[i]) && std::isnan(ref[i])) << "row " << r << " outside [" << r0 << ", " << r1 << ") written";
              continue;
            }
            ASSERT_EQ(fast[i], ref[i]) << "M " << k.M << " C " << k.C << " " << k.H << "x" << k.W << " variant " << variant
                                       << " index " << i;
          }
    }
}

TEST(Winograd4, SameBitsAtEveryThreadCount) {
  Rng rng(5);
  const Tensor x = random_tensor<float>({32, 50, 70}, rng), w = random_tensor<float>({48, 32, 3, 3}, rng);
  const Winograd4Weights u = winograd4_weights(w.data(), 48, 32);
  Tensor a({48, 50, 70}), b({48, 50, 70});
  const int before = num_threads();
  set_num_threads(1);
  winograd4_conv3x3_rows(u, x.data(), 50, 70, 0, 50, {}, a.data());
  set_num_threads(2);
  winograd4_conv3x3_rows(u, x.data(), 50, 70, 0, 50, {}, b.data());
  set_num_threads(before);
  for (int64_t i = 0; i < a.numel(); ++i) ASSERT_EQ(a[i], b[i]) << i;
}

// Rounding bound, as for F(2x2) (winograd_test.cc): every output is a signed sum of products
// u_xi * v_xi with v = B^T d B (each 1-D pass at most 3 roundings deep, two passes), u rounded once
// from double, the sum over c one fma chain (C roundings), Y = A^T q A (at most 3 + 3 deep). So each
// term carries at most C + 13 roundings and
//   |y - y_exact| <= gamma_{C+13} * sum_c sum_xi |A_a,i A_b,j| |u_xi| (|B^T| |d| |B|)_xi.
// A wrong transform errs by O(|y|), far above it. Also printed: how much larger the largest error is
// than F(2x2)'s on the same data (the price of the 4x4 tile).
TEST(Winograd4, WithinTheDerivedBoundOfTheExactConvolution) {
  const double unit = std::ldexp(1.0, -24);
  static const double BT[6][6] = {{4, 0, -5, 0, 1, 0}, {0, -4, -4, 1, 1, 0}, {0, 4, -4, -1, 1, 0},
                                  {0, -2, -1, 2, 1, 0}, {0, 2, -1, -2, 1, 0}, {0, 4, 0, -5, 0, 1}};
  static const double AT[4][6] = {{1, 1, 1, 1, 1, 0}, {0, 1, -1, 2, -2, 0}, {0, 1, 1, 4, 4, 0}, {0, 1, -1, 8, -8, 1}};
  for (const Case& k : {Case{16, 64, 18, 22}, Case{9, 128, 9, 13}, Case{64, 17, 20, 20}}) {
    Rng rng(static_cast<uint64_t>(k.C));
    const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng);
    const Winograd4Weights u = winograd4_weights(w.data(), k.M, k.C);
    Tensor y({k.M, k.H, k.W}), y2({k.M, k.H, k.W});
    winograd4_conv3x3_rows(u, x.data(), k.H, k.W, 0, k.H, {}, y.data());
    winograd_conv3x3(winograd_weights(w.data(), k.M, k.C), x.data(), k.H, k.W, {}, y2.data());
    TensorT<double> xd({1, k.C, k.H, k.W}), wd({k.M, k.C, 3, 3});
    for (int64_t i = 0; i < x.numel(); ++i) xd[i] = x[i];
    for (int64_t i = 0; i < w.numel(); ++i) wd[i] = w[i];
    const TensorT<double> exact = ref::conv2d<double>(xd, wd, nullptr, 1, 1, 1, 1);
    const double n = static_cast<double>(k.C + 13), gamma = n * unit / (1 - n * unit);
    double worst = 0, largest = 0, largest2 = 0;
    for (int64_t ty = 0; ty < (k.H + 3) / 4; ++ty)
      for (int64_t tx = 0; tx < (k.W + 3) / 4; ++tx) {
        std::vector<double> vabs(static_cast<size_t>(36 * k.C));  // |B^T| |d| |B| per channel
        for (int64_t c = 0; c < k.C; ++c)
          for (int i = 0; i < 6; ++i)
            for (int j = 0; j < 6; ++j) {
              double s = 0;
              for (int r = 0; r < 6; ++r)
                for (int q = 0; q < 6; ++q) {
                  const int64_t iy = 4 * ty - 1 + r, ix = 4 * tx - 1 + q;
                  if (iy >= 0 && iy < k.H && ix >= 0 && ix < k.W)
                    s += std::abs(BT[i][r] * BT[j][q]) * std::abs(x[(c * k.H + iy) * k.W + ix]);
                }
              vabs[static_cast<size_t>((6 * i + j) * k.C + c)] = s;
            }
        for (int64_t m = 0; m < k.M; ++m)
          for (int a = 0; a < 4; ++a)
            for (int b = 0; b < 4; ++b) {
              const int64_t oy = 4 * ty + a, ox = 4 * tx + b;
              if (oy >= k.H || ox >= k.W) continue;
              double mag = 0;
              for (int xi = 0; xi < 36; ++xi)
                for (int64_t c = 0; c < k.C; ++c)
                  mag += std::abs(AT[a][xi / 6] * AT[b][xi % 6]) * std::abs(u.plain[static_cast<size_t>((xi * k.M + m) * k.C + c)]) *
                         vabs[static_cast<size_t>(xi * k.C + c)];
              const int64_t i = (m * k.H + oy) * k.W + ox;
              const double err = std::abs(y[i] - exact[i]);
              ASSERT_LE(err, gamma * mag) << "M " << k.M << " C " << k.C << " output (" << m << ", " << oy << ", " << ox << ")";
              worst = std::max(worst, err / (gamma * mag));
              largest = std::max(largest, err);
              largest2 = std::max(largest2, std::abs(y2[i] - exact[i]));
            }
      }
    EXPECT_GT(largest, 0.0) << "rounding should be visible: the kernel cannot be exact in fp32";
    std::printf("C %lld: worst error %.3g of the bound, largest absolute %.3g (F(2x2): %.3g)\n", static_cast<long long>(k.C),
                worst, largest, largest2);
  }
}

// SuperPoint's bands: rows [r0, r1) of a band cut from a larger image (its rows [i0, i0 + h)),
// anchored where the image's tile rows fall, equal the whole image's rows bit for bit.
TEST(Winograd4, BandOfALargerImageEqualsTheImageRows) {
  Rng rng(9);
  const int64_t C = 32, M = 24, H = 40, W = 37;
  const Tensor x = random_tensor<float>({C, H, W}, rng), w = random_tensor<float>({M, C, 3, 3}, rng), b = random_tensor<float>({M}, rng);
  OutputStage ep;
  ep.bias = b.data();
  ep.relu = true;
  const Winograd4Weights u = winograd4_weights(w.data(), M, C);
  Tensor whole({M, H, W});
  winograd4_conv3x3_rows(u, x.data(), H, W, 0, H, ep, whole.data());
  for (auto [y0, y1] : {std::pair<int64_t, int64_t>{0, 16}, {16, 32}, {32, 40}, {8, 20}}) {
    const int64_t i0 = std::max<int64_t>(0, y0 - 2), i1 = std::min(H, y1 + 2), h = i1 - i0;
    Tensor band({C, h, W}), out = Tensor::full({M, h, W}, NAN);
    for (int64_t c = 0; c < C; ++c)
      for (int64_t r = 0; r < h; ++r)
        for (int64_t q = 0; q < W; ++q) band[(c * h + r) * W + q] = x[(c * H + i0 + r) * W + q];
    winograd4_conv3x3_rows(u, band.data(), h, W, y0 - i0, y1 - i0, ep, out.data());
    for (int64_t m = 0; m < M; ++m)
      for (int64_t r = y0; r < y1; ++r)
        for (int64_t q = 0; q < W; ++q)
          ASSERT_EQ(out[(m * h + r - i0) * W + q], whole[(m * H + r) * W + q]) << "band " << y0 << ".." << y1 << " row " << r;
  }
}

// The fused 2x2 max-pool: the kernel and its scalar statement equal the unfused rows pooled in
// the max-pool's order, bit for bit (values and signs, ReLU's zero ties and a negative scale among
// the cases), whole images and row ranges off the tile rows; InferenceConv's pooled rows likewise.
TEST(Winograd4, FusedMaxPoolEqualsTheConvThenThePool) {
  int64_t zeros = 0;  // ReLU's ties over all cases
  for (const Case& k : {Case{16, 32, 22, 70}, Case{64, 64, 16, 40}, Case{13, 5, 2, 38}, Case{8, 40, 6, 34}})
    for (int variant = 0; variant < 3; ++variant) {
      Rng rng(static_cast<uint64_t>(k.M * 17 + k.W + variant));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng);
      // Biases down to -4: whole 2x2 windows below zero, so ReLU leaves ties of zeros to pool.
      const Tensor b = random_tensor<float>({k.M}, rng, -4, 1), s = random_tensor<float>({k.M}, rng, -2, 2), t = random_tensor<float>({k.M}, rng);
      OutputStage ep;
      if (variant >= 1) ep.bias = b.data(), ep.relu = true;
      if (variant == 2) ep.scale = s.data(), ep.shift = t.data();
      const Winograd4Weights u = winograd4_weights(w.data(), k.M, k.C);
      const int64_t h = k.H / 2, wd = k.W / 2, r0 = variant == 1 ? 2 : 0, r1 = variant == 2 ? k.H - 2 : k.H;
      Tensor full({k.M, k.H, k.W});
      winograd4_conv3x3_rows(u, x.data(), k.H, k.W, r0, r1, ep, full.data());
      OutputStage pooled = ep;
      pooled.pool2 = true;
      Tensor fast = Tensor::full({k.M, h, wd}, NAN), ref = Tensor::full({k.M, h, wd}, NAN);
      winograd4_conv3x3_rows(u, x.data(), k.H, k.W, r0, r1, pooled, fast.data());
      winograd4_conv3x3_rows_reference(u, x.data(), k.H, k.W, r0, r1, pooled, ref.data());
      for (int64_t m = 0; m < k.M; ++m)
        for (int64_t i = 0; i < h; ++i)
          for (int64_t j = 0; j < wd; ++j) {
            const int64_t q = (m * h + i) * wd + j;
            if (2 * i < r0 || 2 * i >= r1) {
              ASSERT_TRUE(std::isnan(fast[q]) && std::isnan(ref[q])) << "pooled row " << i << " outside the rows written";
              continue;
            }
            const float* p = full.data() + (m * k.H + 2 * i) * k.W + 2 * j;
            const float want = std::max(std::max(p[0], p[1]), std::max(p[k.W], p[k.W + 1]));
            zeros += want == 0;
            ASSERT_EQ(std::signbit(fast[q]), std::signbit(want)) << "variant " << variant << " at " << q;
            ASSERT_EQ(fast[q], want) << "variant " << variant << " at " << q;
            ASSERT_EQ(ref[q], want) << "variant " << variant << " at " << q;
          }
    }
  EXPECT_GT(zeros, 0) << "ReLU ties were meant to be tested";
}

TEST(Winograd4, InferenceConvPooledRowsEqualTheRowsThenThePool) {
  Rng rng(12);
  const Tensor x = random_tensor<float>({32, 20, 38}, rng), w = random_tensor<float>({24, 32, 3, 3}, rng), b = random_tensor<float>({24}, rng);
  ConvEpilogue ep;
  ep.relu = true;
  for (bool f4 : {false, true}) {
    InferenceConv cv(w, b, ep);
    cv.set_winograd4(f4);
    if (!cv.uses_winograd()) GTEST_SKIP() << "no Winograd kernel in this build";
    EXPECT_EQ(cv.uses_winograd4(), f4);
    for (auto [r0, r1] : {std::pair<int64_t, int64_t>{0, 20}, {2, 14}, {6, 6}}) {
      Tensor full = Tensor::full({24, 20, 38}, NAN), pooled = Tensor::full({24, 10, 19}, NAN);
      cv.forward_rows(x.data(), 20, 38, r0, r1, full.data());
      cv.forward_rows_pooled(x.data(), 20, 38, r0, r1, pooled.data());
      for (int64_t m = 0; m < 24; ++m)
        for (int64_t i = 0; i < 10; ++i)
          for (int64_t j = 0; j < 19; ++j) {
            const float got = pooled[(m * 10 + i) * 19 + j];
            if (2 * i < r0 || 2 * i >= r1) {
              ASSERT_TRUE(std::isnan(got));
              continue;
            }
            const float* p = full.data() + (m * 20 + 2 * i) * 38 + 2 * j;
            ASSERT_EQ(got, std::max(std::max(p[0], p[1]), std::max(p[38], p[39]))) << f4 << " rows " << r0 << ".." << r1;
          }
    }
    Tensor y({24, 10, 19});
    EXPECT_THROW(cv.forward_rows_pooled(x.data(), 20, 38, 1, 5, y.data()), Error);
  }
}

TEST(Winograd4, RejectsBadArguments) {
  Winograd4Weights none;
  float x = 0, y = 0;
  EXPECT_THROW(winograd4_conv3x3_rows(none, &x, 1, 1, 0, 1, {}, &y), Error);
  EXPECT_THROW(winograd4_weights(&x, 0, 3), Error);
  Tensor w({4, 2, 3, 3}), img({2, 4, 4}), out({4, 4, 4});
  const Winograd4Weights u = winograd4_weights(w.data(), 4, 2);
  EXPECT_THROW(winograd4_conv3x3_rows(u, img.data(), 4, 4, 3, 2, {}, out.data()), Error);  // r1 < r0
  EXPECT_THROW(winograd4_conv3x3_rows(u, img.data(), 4, 4, 0, 5, {}, out.data()), Error);  // past H
  OutputStage pooled;
  pooled.pool2 = true;
  EXPECT_THROW(winograd4_conv3x3_rows(u, img.data(), 4, 4, 1, 3, pooled, out.data()), Error);  // odd rows
}

}  // namespace
}  // namespace evn
