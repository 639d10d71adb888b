// Centred bf16 rounding (InferenceConv::set_input_offsets, OutputStage::in_offset): on both bf16
// 3x3 kernels (Winograd c16 and direct) an input that rides on a per-channel offset comes out
// near-exact away from the border, where plain rounding loses the offset's bits, and no worse than
// plain at the border; the
// rows, pixel and tile forms keep the dense values; null offsets give the plain bits back, fp32
// layers ignore them; channel_offsets are the sampled rows' means.
#include <gtest/gtest.h>

#include <cmath>

#include "core/conv_inference.h"
#include "core/gemm_packed_bf16.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {
using test::random_tensor;

// Channels at 2 .. 4 with a spread of 0.01 around it: the offset is 300x the signal.
Tensor offset_input(Rng& rng, int64_t C, int64_t H, int64_t W) {
  Tensor x({C, H, W});
  for (int64_t c = 0; c < C; ++c) {
    const double d = rng.uniform(2, 4);
    for (int64_t p = 0; p < H * W; ++p) x[c * H * W + p] = static_cast<float>(d + rng.uniform(-0.01, 0.01));
  }
  return x;
}

TEST(CentredBf16, OffsetInputsComeOutNearExactOnBothKernels) {
  if (effective_precision(Precision::kBf16) != Precision::kBf16) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  const int64_t M = 32, C = 48, H = 11, W = 19;  // odd: the last tile row and column hang over the border
  Rng rng(41);
  const Tensor x = offset_input(rng, C, H, W), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  const Tensor b = random_tensor<float>({M}, rng);
  const std::vector<double> ref = test::conv3x3_exact(x, w, b, M, C, H, W);
  const std::vector<float> mu = channel_offsets(x.data(), C, H, W);
  for (bool winograd : {true, false}) {
    InferenceConv cv(w, b, ConvEpilogue{}, Precision::kBf16);
    cv.set_winograd(winograd);
    ASSERT_EQ(cv.uses_winograd(), winograd);
    ASSERT_TRUE(cv.takes_input_offsets());
    Tensor plain({M, H, W}), centred({M, H, W});
    cv.forward(x.data(), H, W, plain.data());
    cv.set_input_offsets(mu.data());
    cv.forward(x.data(), H, W, centred.data());
    // Interior outputs: plain rounding errs by about 2^-9 of the offset's share of each output,
    // centred by 2^-9 of the spread's and the fp32 sums: 30x less at the least. The outer ring
    // reads the border, which is -mu after the shift: there the weights' bf16 rounding times mu
    // stays (as large as plain rounding's error, not larger). A border read as zero after the
    // shift, or a bias without conv(mu), errs by whole units.
    double ip = 0, ic = 0, rp = 0, rc = 0;
    for (int64_t m = 0; m < M; ++m)
      for (int64_t r = 0; r < H; ++r)
        for (int64_t c = 0; c < W; ++c) {
          const int64_t i = (m * H + r) * W + c;
          const double dp = std::fabs(plain[i] - ref[static_cast<size_t>(i)]), dc = std::fabs(centred[i] - ref[static_cast<size_t>(i)]);
          const bool ring = r == 0 || c == 0 || r == H - 1 || c == W - 1;
          (ring ? rp : ip) = std::max(ring ? rp : ip, dp);
          (ring ? rc : ic) = std::max(ring ? rc : ic, dc);
        }
    const char* k = winograd ? "winograd" : "direct";
    EXPECT_GT(ip, 1e-2) << k << ": the offset should cost plain bf16 its bits";
    EXPECT_LT(ic, ip / 30) << k << ": interior, plain " << ip << ", centred " << ic;
    EXPECT_LT(ic, 5e-4) << k;
    EXPECT_LT(rc, 1.5 * std::max(rp, ip)) << k << ": the outer ring, plain " << rp << ", centred " << rc;
    // Null offsets: the plain bits again.
    cv.set_input_offsets(nullptr);
    Tensor again({M, H, W});
    cv.forward(x.data(), H, W, again.data());
    for (int64_t i = 0; i < again.numel(); ++i) ASSERT_EQ(again[i], plain[i]) << i;
  }
}

TEST(CentredBf16, RowsPixelsAndTilesKeepTheDenseValues) {
  if (effective_precision(Precision::kBf16) != Precision::kBf16) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  const int64_t M = 32, C = 32, H = 10, W = 14, TW = 7;
  Rng rng(43);
  const Tensor x = offset_input(rng, C, H, W), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  const Tensor b = random_tensor<float>({M}, rng);
  ConvEpilogue ep;
  ep.relu = true;
  const std::vector<float> mu = channel_offsets(x.data(), C, H, W);
  for (bool winograd : {true, false}) {
    InferenceConv cv(w, b, ep, Precision::kBf16);
    cv.set_winograd(winograd);
    cv.set_input_offsets(mu.data());
    Tensor dense({M, H, W}), rows = Tensor::full({M, H, W}, NAN), some = Tensor::full({M, H, W}, NAN);
    cv.forward(x.data(), H, W, dense.data());
    cv.forward_rows(x.data(), H, W, 2, 6, rows.data());
    std::vector<uint8_t> listed(static_cast<size_t>(H * W), 0);
    if (winograd) {
      const std::vector<int32_t> tiles = {0, 6, 7, 20, 34};  // corners and edges of the 5 x 7 tiles
      cv.forward_tiles(x.data(), H, W, tiles, some.data());
      for (int32_t t : tiles)
        for (int a = 0; a < 2; ++a)
          for (int e = 0; e < 2; ++e) listed[static_cast<size_t>((2 * (t / TW) + a) * W + 2 * (t % TW) + e)] = 1;
    } else {
      const std::vector<int32_t> pix = {0, 1, 13, 14, 70, 71, 72, 139};  // corners, edges, a run
      cv.forward_pixels(x.data(), H, W, pix, some.data());
      for (int32_t p : pix) listed[static_cast<size_t>(p)] = 1;
    }
    for (int64_t m = 0; m < M; ++m)
      for (int64_t p = 0; p < H * W; ++p) {
        const int64_t i = m * H * W + p, r = p / W;
        if (r >= 2 && r < 6) {
          ASSERT_EQ(rows[i], dense[i]) << (winograd ? "winograd" : "direct") << " rows at " << i;
        }
        if (listed[static_cast<size_t>(p)]) {
          ASSERT_EQ(some[i], dense[i]) << (winograd ? "winograd" : "direct") << " at " << i;
        }
      }
  }
}

TEST(CentredBf16, Fp32LayersIgnoreOffsets) {
  const int64_t M = 16, C = 16, H = 6, W = 9;
  Rng rng(47);
  const Tensor x = offset_input(rng, C, H, W), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  const Tensor b = random_tensor<float>({M}, rng);
  InferenceConv cv(w, b, ConvEpilogue{}, Precision::kFp32);
  EXPECT_FALSE(cv.takes_input_offsets());
  Tensor a({M, H, W}), c({M, H, W});
  cv.forward(x.data(), H, W, a.data());
  const std::vector<float> mu = channel_offsets(x.data(), C, H, W);
  cv.set_input_offsets(mu.data());
  cv.forward(x.data(), H, W, c.data());
  for (int64_t i = 0; i < a.numel(); ++i) ASSERT_EQ(a[i], c[i]) << i;
}

TEST(CentredBf16, ChannelOffsetsAreTheSampledRowsMeans) {
  const int64_t C = 5, H = 13, W = 37;
  Rng rng(53);
  Tensor x = random_tensor<float>({C, H, W}, rng, -1, 3);
  x[2 * H * W + 4 * W + 3] = NAN;  // counts as zero (a row that is sampled)
  const std::vector<float> mu = channel_offsets(x.data(), C, H, W);
  for (int64_t c = 0; c < C; ++c) {
    double s = 0;
    int64_t n = 0;
    for (int64_t r = 0; r < H; r += kOffsetRowStride)
      for (int64_t j = 0; j < W; ++j, ++n) {
        const float v = x[(c * H + r) * W + j];
        s += std::isnan(v) ? 0.0 : v;
      }
    EXPECT_EQ(mu[static_cast<size_t>(c)], round_to_bf16(static_cast<float>(s / static_cast<double>(n)))) << "channel " << c;
    EXPECT_EQ(mu[static_cast<size_t>(c)], round_to_bf16(mu[static_cast<size_t>(c)])) << "bf16 values";
  }
}

}  // namespace
}  // namespace evn
