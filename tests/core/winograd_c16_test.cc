// Winograd F(2x2, 3x3) in bf16 on the c16 layout (core/winograd_c16.h): within a derived bound of
// the exact convolution (computed here in double, directly, and checked against an exact Winograd
// statement) and within fp32 summation error of the same algorithm with the kernel's bf16 roundings
// emulated, for the forward weights and for the transposed-flipped ones against the exact
// gradient-input convolution written as a scatter; the same bits at any thread count; the layout
// round trip; clear errors for shapes the kernel does not take.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "core/conv_inference.h"
#include "core/gemm_packed_bf16.h"
#include "core/parallel.h"
#include "core/winograd_c16.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {
using test::random_tensor;

struct Case {
  int64_t M, C, H, W;
};
// Sizes odd and even, one tile and many, M's register blocks of 64 with tails of 16 / 32 / 48, and a
// row longer than one chunk of tiles (16 x 16 channels: 336 tiles a chunk).
const Case kCases[] = {{16, 16, 1, 1},  {32, 16, 5, 7},   {48, 32, 4, 13},  {64, 64, 9, 20},
                       {80, 48, 3, 700}, {128, 64, 12, 9}, {16, 128, 6, 30}, {64, 16, 17, 2}};

// y[m][r][c] = b[m] + sum w[m][k][kh][kw] x[k][r + kh - 1][c + kw - 1], exact in double; the
// sum of the magnitudes of the exact Winograd terms each output is made of (the bound's scale); and
// emu: the kernel's roundings emulated (V in fp32 in the kernel's operation order, U from double,
// each rounded to bf16 once), the rest in double, so it differs from the kernel only by the
// kernel's fp32 sums.
void exact(const Tensor& x, const Tensor& w, const Tensor& b, int64_t M, int64_t C, int64_t H, int64_t W,
           std::vector<double>& y, std::vector<double>& mag, std::vector<double>* emu = nullptr) {
  y = test::conv3x3_exact(x, w, b, M, C, H, W);
  mag.assign(y.size(), 0);
  if (emu) emu->assign(y.size(), 0);
  // The same outputs as the exact Winograd statement: U = G g G^T, V = B^T d B, Y = A^T (U V) A,
  // checked against the direct sums (so the bound's scale is that of the algorithm the kernel runs).
  static const double G[4][3] = {{1, 0, 0}, {0.5, 0.5, 0.5}, {0.5, -0.5, 0.5}, {0, 0, 1}};
  static const double BT[4][4] = {{1, 0, -1, 0}, {0, 1, 1, 0}, {0, -1, 1, 0}, {0, 1, 0, -1}};
  static const double AT[2][4] = {{1, 1, 1, 0}, {0, 1, -1, -1}};
  std::vector<double> U(static_cast<size_t>(16 * M * C)), Ub(U.size());
  for (int64_t m = 0; m < M; ++m)
    for (int64_t k = 0; k < C; ++k)
      for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) {
          double s = 0;
          for (int a = 0; a < 3; ++a)
            for (int e = 0; e < 3; ++e) s += G[i][a] * w[((m * C + k) * 3 + a) * 3 + e] * G[j][e];
          U[static_cast<size_t>(((4 * i + j) * M + m) * C + k)] = s;
          Ub[static_cast<size_t>(((4 * i + j) * M + m) * C + k)] = round_to_bf16(static_cast<float>(s));
        }
  for (int64_t ty = 0; ty < (H + 1) / 2; ++ty)
    for (int64_t tx = 0; tx < (W + 1) / 2; ++tx) {
      std::vector<double> V(static_cast<size_t>(16 * C)), Va(V.size()), Vb(V.size());
      for (int64_t k = 0; k < C; ++k) {
        float d[4][4], s[4][4];
        for (int a = 0; a < 4; ++a)
          for (int e = 0; e < 4; ++e) {
            const int64_t rr = 2 * ty - 1 + a, cc = 2 * tx - 1 + e;
            d[a][e] = rr >= 0 && rr < H && cc >= 0 && cc < W ? x[(k * H + rr) * W + cc] : 0.0f;
          }
        for (int a = 0; a < 4; ++a)
          s[a][0] = d[a][0] - d[a][2], s[a][1] = d[a][1] + d[a][2], s[a][2] = d[a][2] - d[a][1], s[a][3] = d[a][1] - d[a][3];
        for (int j = 0; j < 4; ++j) {
          const float v[4] = {s[0][j] - s[2][j], s[1][j] + s[2][j], s[2][j] - s[1][j], s[1][j] - s[3][j]};
          for (int i = 0; i < 4; ++i) Vb[static_cast<size_t>((4 * i + j) * C + k)] = round_to_bf16(v[i]);
        }
      }
      for (int64_t k = 0; k < C; ++k)
        for (int i = 0; i < 4; ++i)
          for (int j = 0; j < 4; ++j) {
            double s = 0, sa = 0;
            for (int a = 0; a < 4; ++a)
              for (int e = 0; e < 4; ++e) {
                const int64_t rr = 2 * ty - 1 + a, cc = 2 * tx - 1 + e;
                const double d = rr >= 0 && rr < H && cc >= 0 && cc < W ? x[(k * H + rr) * W + cc] : 0.0;
                s += BT[i][a] * d * BT[j][e];
                sa += std::abs(BT[i][a] * d * BT[j][e]);
              }
            V[static_cast<size_t>((4 * i + j) * C + k)] = s;
            Va[static_cast<size_t>((4 * i + j) * C + k)] = sa;
          }
      for (int64_t m = 0; m < M; ++m)
        for (int oa = 0; oa < 2; ++oa)
          for (int ob = 0; ob < 2; ++ob) {
            const int64_t r = 2 * ty + oa, c = 2 * tx + ob;
            if (r >= H || c >= W) continue;
            double yw = b[m], sm = 0, ye = b[m];
            for (int xi = 0; xi < 16; ++xi) {
              const double a = AT[oa][xi / 4] * AT[ob][xi % 4];
              if (a == 0) continue;
              for (int64_t k = 0; k < C; ++k) {
                const double u = U[static_cast<size_t>((xi * M + m) * C + k)];
                yw += a * u * V[static_cast<size_t>(xi * C + k)];
                ye += a * Ub[static_cast<size_t>((xi * M + m) * C + k)] * Vb[static_cast<size_t>(xi * C + k)];
                sm += std::abs(u) * Va[static_cast<size_t>(xi * C + k)];
              }
            }
            const size_t i = static_cast<size_t>((m * H + r) * W + c);
            ASSERT_NEAR(yw, y[i], 1e-9 * (1 + sm)) << "the test's Winograd statement disagrees with the direct sum";
            mag[i] = sm;
            if (emu) (*emu)[i] = ye;
          }
    }
}

// bf16 rounding of U and V (u = 2^-8 each, relative; V's own fp32 rounding is relative to its
// magnitudes), fp32 accumulation over C pairs and the output transform's sums: a derived bound.
double bound(double mag, double bias, int64_t C) {
  const double u = std::ldexp(1.0, -8), f = std::ldexp(1.0, -24);
  return (2 * u + u * u + 1.1 * static_cast<double>(C + 16) * f) * mag + 12 * f * std::abs(bias);
}

Tensor to_c16(const Tensor& x, int64_t C, int64_t H, int64_t W) {
  Tensor o({C / 16, H, W, 16});
  nchw_to_c16(x.data(), C, H, W, o.data());
  return o;
}

TEST(WinogradC16, LayoutRoundTripIsExact) {
  Rng rng(3);
  const Tensor x = random_tensor<float>({32, 5, 7}, rng);
  const Tensor x16 = to_c16(x, 32, 5, 7);
  EXPECT_EQ(x16[((1 * 5 + 2) * 7 + 3) * 16 + 4], x[(20 * 5 + 2) * 7 + 3]);  // channel 20 = block 1, lane 4
  Tensor back({32, 5, 7});
  c16_to_nchw(x16.data(), 32, 5, 7, back.data());
  for (int64_t i = 0; i < x.numel(); ++i) ASSERT_EQ(back[i], x[i]) << i;
}

TEST(WinogradC16, WithinTheDerivedBf16BoundOfTheExactConvolution) {
  if (!winograd_c16_available()) GTEST_SKIP() << "built without AVX512_BF16";
  for (const Case& k : kCases)
    for (int relu = 0; relu < 2; ++relu) {
      SCOPED_TRACE(::testing::Message() << "M " << k.M << " C " << k.C << " " << k.H << "x" << k.W << " relu " << relu);
      Rng rng(static_cast<uint64_t>(k.M * 131 + k.C * 7 + k.H * 3 + k.W + relu));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng, -0.3, 0.3);
      const Tensor b = random_tensor<float>({k.M}, rng);
      std::vector<double> ye, mag, emu;
      exact(x, w, b, k.M, k.C, k.H, k.W, ye, mag, &emu);
      const WinogradC16Weights u = winograd_c16_weights(w.data(), k.M, k.C);
      Tensor y16 = Tensor::full({k.M / 16, k.H, k.W, 16}, NAN);
      winograd_c16_conv3x3(u, to_c16(x, k.C, k.H, k.W).data(), k.H, k.W, b.data(), relu != 0, y16.data());
      Tensor y({k.M, k.H, k.W});
      c16_to_nchw(y16.data(), k.M, k.H, k.W, y.data());
      double worst = 0;
      for (int64_t m = 0; m < k.M; ++m)
        for (int64_t p = 0; p < k.H * k.W; ++p) {
          const size_t i = static_cast<size_t>(m * k.H * k.W + p);
          const double want = relu ? std::max(0.0, ye[i]) : ye[i], lim = bound(mag[i], b[m], k.C);
          const double got = y[static_cast<int64_t>(i)], e = relu ? std::max(0.0, emu[i]) : emu[i];
          ASSERT_LE(std::abs(got - want), lim) << "channel " << m << " pixel " << p << ": got " << got << ", exact " << want;
          // Against the emulated roundings only the kernel's fp32 sums remain: ~1e-5 of the magnitudes.
          ASSERT_LE(std::abs(got - e), 1.1 * static_cast<double>(k.C + 16) * std::ldexp(1.0, -24) * (mag[i] + std::abs(b[m])))
              << "channel " << m << " pixel " << p << ": got " << got << ", bf16 emulation " << e;
          worst = std::max(worst, std::abs(got - want) / lim);
        }
      EXPECT_GT(worst, 0.0) << "no bf16 rounding seen: is the kernel running in fp32?";
    }
}

TEST(WinogradC16, NchwFormEqualsTheC16FormBitForBit) {
  if (!winograd_c16_available()) GTEST_SKIP() << "built without AVX512_BF16";
  // Chunks of 24 tiles: rows shorter than one, exactly one, and one plus a partial; odd sizes.
  const Case cases[] = {{16, 16, 1, 1}, {32, 48, 7, 9}, {64, 64, 10, 48}, {80, 32, 5, 101}, {256, 128, 4, 20}};
  for (const Case& k : cases)
    for (int affine = 0; affine < 2; ++affine) {
      SCOPED_TRACE(::testing::Message() << "M " << k.M << " C " << k.C << " " << k.H << "x" << k.W << " affine " << affine);
      Rng rng(static_cast<uint64_t>(k.M + 17 * k.C + k.H * k.W + affine));
      const Tensor x = random_tensor<float>({k.C, k.H, k.W}, rng), w = random_tensor<float>({k.M, k.C, 3, 3}, rng, -0.3, 0.3);
      const Tensor b = random_tensor<float>({k.M}, rng), sc = random_tensor<float>({k.M}, rng, 0.5, 2),
                   sh = random_tensor<float>({k.M}, rng);
      const WinogradC16Weights u = winograd_c16_weights(w.data(), k.M, k.C);
      Tensor y16({k.M / 16, k.H, k.W, 16}), ref({k.M, k.H, k.W});
      winograd_c16_conv3x3(u, to_c16(x, k.C, k.H, k.W).data(), k.H, k.W, b.data(), true, y16.data());
      c16_to_nchw(y16.data(), k.M, k.H, k.W, ref.data());
      OutputStage ep;
      ep.bias = b.data();
      ep.relu = true;
      if (affine) ep.scale = sc.data(), ep.shift = sh.data();
      Tensor y = Tensor::full({k.M, k.H, k.W}, NAN);
      winograd_c16_conv3x3_nchw(u, x.data(), k.H, k.W, ep, y.data());
      for (int64_t m = 0; m < k.M; ++m)
        for (int64_t p = 0; p < k.H * k.W; ++p) {
          const int64_t i = m * k.H * k.W + p;
          const float want = affine ? std::fma(ref[i], sc[m], sh[m]) : ref[i];
          ASSERT_EQ(y[i], want) << "channel " << m << " pixel " << p;
        }
    }
}

// Row ranges and tile lists (runs split across chunks, single tiles, the last column) give the
// dense values bit for bit and leave every other output alone; the fused pool equals the dense
// output pooled in the max-pool's order.
TEST(WinogradC16, RowsTilesAndPoolEqualTheDenseForm) {
  if (!winograd_c16_available()) GTEST_SKIP() << "built without AVX512_BF16";
  const int64_t M = 48, C = 32, H = 10, W = 70, TW = 35;
  Rng rng(21);
  const Tensor x = random_tensor<float>({C, H, W}, rng), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  const Tensor b = random_tensor<float>({M}, rng), sc = random_tensor<float>({M}, rng, -2, 2), sh = random_tensor<float>({M}, rng);
  const WinogradC16Weights u = winograd_c16_weights(w.data(), M, C);
  OutputStage ep;
  ep.bias = b.data();
  ep.relu = true;
  ep.scale = sc.data();  // negative scales too: the pool then sees the affine's order
  ep.shift = sh.data();
  Tensor dense({M, H, W});
  winograd_c16_conv3x3_nchw(u, x.data(), H, W, ep, dense.data());
  Tensor rows = Tensor::full({M, H, W}, NAN);
  winograd_c16_conv3x3_nchw_rows(u, x.data(), H, W, 1, 3, ep, rows.data());
  std::vector<int32_t> tiles;
  for (int32_t t : {0, 1, 2, 40, 41}) tiles.push_back(t);
  for (int32_t t = 70; t < 70 + 30; ++t) tiles.push_back(t);  // a run longer than one chunk (24)
  tiles.push_back(4 * TW + TW - 1);                              // the last column
  Tensor some = Tensor::full({M, H, W}, NAN);
  winograd_c16_conv3x3_nchw_tiles(u, x.data(), H, W, tiles, ep, some.data());
  std::vector<uint8_t> listed(static_cast<size_t>(H * W), 0);
  for (int32_t t : tiles)
    for (int a = 0; a < 2; ++a)
      for (int e = 0; e < 2; ++e) listed[static_cast<size_t>((2 * (t / TW) + a) * W + 2 * (t % TW) + e)] = 1;
  for (int64_t m = 0; m < M; ++m)
    for (int64_t p = 0; p < H * W; ++p) {
      const int64_t i = m * H * W + p, r = p / W;
      if (r >= 2 && r < 6) ASSERT_EQ(rows[i], dense[i]) << "rows: channel " << m << " pixel " << p;
      else ASSERT_TRUE(std::isnan(rows[i])) << "rows: pixel " << p << " outside the range written";
      if (listed[static_cast<size_t>(p)]) ASSERT_EQ(some[i], dense[i]) << "tiles: channel " << m << " pixel " << p;
      else ASSERT_TRUE(std::isnan(some[i])) << "tiles: pixel " << p << " not listed but written";
    }
  OutputStage pool = ep;
  pool.pool2 = true;
  Tensor pooled({M, H / 2, W / 2});
  winograd_c16_conv3x3_nchw(u, x.data(), H, W, pool, pooled.data());
  for (int64_t m = 0; m < M; ++m)
    for (int64_t r = 0; r < H / 2; ++r)
      for (int64_t c = 0; c < W / 2; ++c) {
        const float* d = dense.data() + (m * H + 2 * r) * W + 2 * c;
        ASSERT_EQ(pooled[(m * (H / 2) + r) * (W / 2) + c], std::max(std::max(d[0], d[1]), std::max(d[W], d[W + 1])))
            << "pooled channel " << m << " at " << r << ", " << c;
      }
  EXPECT_THROW(winograd_c16_conv3x3_nchw_tiles(u, x.data(), H, W, {3, 2}, ep, some.data()), std::exception);
  EXPECT_THROW(winograd_c16_conv3x3_nchw(u, x.data(), 9, W, pool, pooled.data()), std::exception);
}

// A bf16 InferenceConv with 16-multiple channels runs this kernel (rows, tiles and the fused pool
// through it too); set_winograd(false) gives the direct bf16 kernel's bits instead.
TEST(WinogradC16, Bf16InferenceConvRunsItAndCanOptOut) {
  if (!winograd_c16_available()) GTEST_SKIP() << "built without AVX512_BF16";
  const int64_t M = 32, C = 48, H = 12, W = 18;
  Rng rng(30);
  const Tensor x = random_tensor<float>({C, H, W}, rng), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  const Tensor b = random_tensor<float>({M}, rng);
  ConvEpilogue ep;
  ep.relu = true;
  for (int64_t m = 0; m < M; ++m) ep.scale.push_back(static_cast<float>(rng.uniform(0.5, 2))), ep.shift.push_back(0.1f);
  InferenceConv cv(w, b, ep, Precision::kBf16);
  ASSERT_TRUE(cv.uses_winograd());
  OutputStage os;
  os.bias = b.data();
  os.relu = true;
  os.scale = ep.scale.data();
  os.shift = ep.shift.data();
  Tensor got({M, H, W}), want({M, H, W});
  cv.forward(x.data(), H, W, got.data());
  winograd_c16_conv3x3_nchw(winograd_c16_weights(w.data(), M, C), x.data(), H, W, os, want.data());
  for (int64_t i = 0; i < got.numel(); ++i) ASSERT_EQ(got[i], want[i]) << i;
  Tensor pooled({M, H / 2, W / 2}), tiles = Tensor::full({M, H, W}, NAN);
  cv.forward_pooled(x.data(), H, W, pooled.data());
  cv.forward_tiles(x.data(), H, W, {5, 6, 30}, tiles.data());
  for (int64_t m = 0; m < M; ++m) {
    EXPECT_EQ(tiles[(m * H + 1) * W + 11], want[(m * H + 1) * W + 11]);  // tile 5 (9 a row): rows 0-1, columns 10-11
    const float* d = want.data() + (m * H + 2) * W + 4;                   // pooled (1, 2): rows 2-3, columns 4-5
    EXPECT_EQ(pooled[(m * (H / 2) + 1) * (W / 2) + 2], std::max(std::max(d[0], d[1]), std::max(d[W], d[W + 1])));
  }
  cv.set_winograd(false);
  EXPECT_FALSE(cv.uses_winograd());
  cv.forward(x.data(), H, W, got.data());
  conv3x3_direct_bf16_rows(x.data(), ConvShape{C, H, W, 3, 3, 1, 1, 1, 1}, pack_conv3x3_weights_bf16(w.data(), M, C), M, os,
                           0, H, want.data());
  for (int64_t i = 0; i < got.numel(); ++i) ASSERT_EQ(got[i], want[i]) << "direct, at " << i;
}

TEST(WinogradC16, TransposedFlippedWeightsGiveTheGradientInput) {
  if (!winograd_c16_available()) GTEST_SKIP() << "built without AVX512_BF16";
  const int64_t M = 48, C = 32, H = 11, W = 14;
  Rng rng(11);
  const Tensor dy = random_tensor<float>({M, H, W}, rng), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  // dx[c][r + kh - 1][q + kw - 1] += w[m][c][kh][kw] dy[m][r][q]: the adjoint of the forward, as a scatter.
  std::vector<double> dx(static_cast<size_t>(C * H * W), 0.0);
  for (int64_t m = 0; m < M; ++m)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t r = 0; r < H; ++r)
        for (int64_t q = 0; q < W; ++q)
          for (int kh = 0; kh < 3; ++kh)
            for (int kw = 0; kw < 3; ++kw) {
              const int64_t rr = r + kh - 1, cc = q + kw - 1;
              if (rr >= 0 && rr < H && cc >= 0 && cc < W)
                dx[static_cast<size_t>((c * H + rr) * W + cc)] +=
                    static_cast<double>(w[((m * C + c) * 3 + kh) * 3 + kw]) * dy[(m * H + r) * W + q];
            }
  // The bound's scale from the exact Winograd statement of the flipped convolution.
  Tensor wf({C, M, 3, 3});
  for (int64_t m = 0; m < M; ++m)
    for (int64_t c = 0; c < C; ++c)
      for (int t = 0; t < 9; ++t) wf[(c * M + m) * 9 + (8 - t)] = w[(m * C + c) * 9 + t];
  std::vector<double> ye, mag;
  exact(dy, wf, Tensor::zeros({C}), C, M, H, W, ye, mag);
  const WinogradC16Weights u = winograd_c16_weights(w.data(), M, C, /*transpose_flip=*/true);
  ASSERT_EQ(u.M, C);
  ASSERT_EQ(u.C, M);
  Tensor g16({C / 16, H, W, 16}), g({C, H, W});
  winograd_c16_conv3x3(u, to_c16(dy, M, H, W).data(), H, W, nullptr, false, g16.data());
  c16_to_nchw(g16.data(), C, H, W, g.data());
  for (int64_t i = 0; i < g.numel(); ++i) {
    ASSERT_NEAR(ye[static_cast<size_t>(i)], dx[static_cast<size_t>(i)], 1e-9 * (1 + mag[static_cast<size_t>(i)]));
    ASSERT_LE(std::abs(g[i] - dx[static_cast<size_t>(i)]), bound(mag[static_cast<size_t>(i)], 0, M)) << "index " << i;
  }
}

TEST(WinogradC16, SameBitsAtAnyThreadCount) {
  if (!winograd_c16_available()) GTEST_SKIP() << "built without AVX512_BF16";
  const int64_t M = 64, C = 64, H = 37, W = 90;
  Rng rng(5);
  const Tensor x = random_tensor<float>({C, H, W}, rng), w = random_tensor<float>({M, C, 3, 3}, rng, -0.3, 0.3);
  const Tensor b = random_tensor<float>({M}, rng);
  const Tensor x16 = to_c16(x, C, H, W);
  const WinogradC16Weights u = winograd_c16_weights(w.data(), M, C);
  Tensor y1({M / 16, H, W, 16}), y2({M / 16, H, W, 16});
  const int before = num_threads();
  set_num_threads(1);
  winograd_c16_conv3x3(u, x16.data(), H, W, b.data(), true, y1.data());
  set_num_threads(2);
  winograd_c16_conv3x3(u, x16.data(), H, W, b.data(), true, y2.data());
  set_num_threads(before);
  for (int64_t i = 0; i < y1.numel(); ++i) ASSERT_EQ(y1[i], y2[i]) << i;
}

TEST(WinogradC16, ShapesItDoesNotTakeAreClearErrors) {
  Rng rng(1);
  const Tensor w = random_tensor<float>({17, 32, 3, 3}, rng);
  try {
    winograd_c16_weights(w.data(), 17, 32);
    FAIL() << "17 outputs accepted";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("outputs (17)"), std::string::npos) << e.what();
  }
  EXPECT_THROW(nchw_to_c16(w.data(), 17, 1, 1, nullptr), std::exception);
  WinogradC16Weights bad;
  bad.M = 16;
  bad.C = 16;  // no words
  float x = 0, y = 0;
  EXPECT_THROW(winograd_c16_conv3x3(bad, &x, 1, 1, nullptr, false, &y), std::exception);
}

}  // namespace
}  // namespace evn
