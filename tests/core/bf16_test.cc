// bf16 operands with fp32 accumulation: the rounding itself, the packed GEMM and the convolutions
// against double references, within a derived bound rather than a guessed tolerance.
//
// The bound. Rounding an operand to bf16 (8 significant bits, nearest even) gives a' = a (1 + d)
// with |d| <= u = 2^-8. A product of two bf16 numbers has at most 16 significant bits, so it is
// exact in fp32. Summing n such terms (bias included) in fp32, in any order, errs by at most
// g_n sum |a' b'| with g_n = n 2^-24 / (1 - n 2^-24) (Higham, Accuracy and Stability, 2.4). So with
// S = sum |a b| over the exact operands:
//   |computed - exact| <= (2u + u^2) S + g_n (1 + u)^2 S.
// Against a reference built from the already-rounded operands only g_n remains: that sharper check
// catches a kernel that rounds differently (truncation errs by up to 2u and would fail it).
// Denormals are flushed by the hardware; the random operands here are never denormal.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <tuple>

#include "core/batchnorm.h"
#include "core/conv2d.h"
#include "core/conv3x3_bf16.h"
#include "core/gemm_packed_bf16.h"
#include "core/parallel.h"
#include "core/pool.h"
#include "core/precision.h"
#include "core/reference/reference.h"
#include "core/relu_batchnorm.h"
#include "tests/common/conv_cases.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {

constexpr double kU = 1.0 / 256;  // bf16 unit roundoff 2^-8
double gamma_n(double n) { return n * std::ldexp(1.0, -24) / (1 - n * std::ldexp(1.0, -24)); }
double bf16_bound(double S, double n) { return (2 * kU + kU * kU) * S + gamma_n(n) * (1 + kU) * (1 + kU) * S; }

uint32_t bits(float x) {
  uint32_t u;
  std::memcpy(&u, &x, 4);
  return u;
}

TEST(Bf16, RoundingIsNearestEvenWithDenormalsFlushed) {
  EXPECT_EQ(float_to_bf16(1.f), 0x3F80);
  EXPECT_EQ(float_to_bf16(1.f + std::ldexp(1.f, -8)), 0x3F80);      // tie between 1 (even) and 1 + 2^-7
  EXPECT_EQ(float_to_bf16(1.f + 3 * std::ldexp(1.f, -8)), 0x3F82);  // tie between 1 + 2^-7 (odd) and 1 + 2^-6
  EXPECT_EQ(float_to_bf16(1.f + std::ldexp(1.f, -8) + std::ldexp(1.f, -20)), 0x3F81);  // just above the tie
  EXPECT_EQ(float_to_bf16(-2.5f), 0xC020);
  EXPECT_EQ(float_to_bf16(1e-40f), 0x0000);   // denormal -> +0
  EXPECT_EQ(float_to_bf16(-1e-40f), 0x8000);  // denormal -> -0
  EXPECT_EQ(float_to_bf16(std::numeric_limits<float>::infinity()), 0x7F80);
  EXPECT_EQ(float_to_bf16(std::numeric_limits<float>::max()), 0x7F80);  // rounds up to infinity
  const uint16_t nan = float_to_bf16(std::numeric_limits<float>::quiet_NaN());
  EXPECT_EQ(nan & 0x7F80, 0x7F80);
  EXPECT_NE(nan & 0x007F, 0);
  // Every rounding lands within u relative and on a representable value.
  Rng rng(31);
  for (int i = 0; i < 10000; ++i) {
    const float x = static_cast<float>(rng.normal() * std::exp(rng.uniform(-20, 20)));
    const float r = round_to_bf16(x);
    EXPECT_LE(std::abs(double(r) - x), kU * std::abs(double(x))) << x;
    EXPECT_EQ(bits(r) & 0xFFFF, 0u);
  }
}

// The array conversion (VCVTNEPS2BF16 in its vector body) gives the scalar rounding's bits on the
// special values (ties, denormals, infinities, NaN, signed zeros) and random ones, body and tail.
TEST(Bf16, ArrayConversionEqualsTheScalarRounding) {
  const float inf = std::numeric_limits<float>::infinity(), nan = std::numeric_limits<float>::quiet_NaN();
  std::vector<float> x = {1.f, 1.f + std::ldexp(1.f, -8), 1.f + 3 * std::ldexp(1.f, -8), -2.5f, 1e-40f, -1e-40f, 0.f,
                          -0.f, inf, -inf, std::numeric_limits<float>::max(), nan, -nan, std::ldexp(1.f, -126)};
  Rng rng(32);
  while (x.size() < 16 * 5 + 7) x.push_back(static_cast<float>(rng.normal() * std::exp(rng.uniform(-30, 30))));
  std::vector<uint16_t> got(x.size());
  floats_to_bf16(x.data(), static_cast<int64_t>(x.size()), got.data());
  for (size_t i = 0; i < x.size(); ++i) {
    const uint16_t want = float_to_bf16(x[i]);
    if (std::isnan(x[i])) {  // a quiet NaN of the same sign either way
      EXPECT_EQ(got[i] & 0xFFC0, want & 0xFFC0) << i;
      continue;
    }
    EXPECT_EQ(got[i], want) << "index " << i << " value " << x[i];
  }
}

TEST(Bf16, PackingRoundsExactlyAsTheScalarReference) {
  // Ties, denormals, signs and random values through every packing path: the packed words must be
  // float_to_bf16 of the inputs bit for bit.
  Rng rng(32);
  const int64_t K = 37, N = 53;  // odd K (a zero pair half), ragged panels
  std::vector<float> v(static_cast<size_t>(K * N));
  for (size_t i = 0; i < v.size(); ++i) {
    switch (i % 5) {
      case 0: v[i] = 1.f + std::ldexp(1.f, -8) * static_cast<float>(1 + 2 * (i % 3)); break;  // ties
      case 1: v[i] = (i % 2 ? -1 : 1) * std::ldexp(1.f, -130); break;                         // denormals
      default: v[i] = static_cast<float>(rng.normal() * 10);
    }
  }
  auto expect_word = [](uint32_t w, float lo, float hi, const std::string& what) {
    EXPECT_EQ(w & 0xFFFF, float_to_bf16(lo)) << what;
    EXPECT_EQ(w >> 16, float_to_bf16(hi)) << what;
  };
  const int64_t K2 = (K + 1) / 2;
  for (int t = 0; t < 2; ++t) {
    const Trans tr = t ? Trans::kYes : Trans::kNo;
    // op(B) [K,N] stored [K,N] (kNo) or [N,K] (kYes); element (k, j).
    auto b_at = [&](int64_t k, int64_t j) { return k >= K ? 0.f : (t ? v[j * K + k] : v[k * N + j]); };
    std::vector<uint32_t> bp(packed_b_bf16_words(K, N));
    pack_b_bf16(tr, K, N, v.data(), t ? K : N, bp.data());
    for (int64_t j = 0; j < (N + kPackNR - 1) / kPackNR * kPackNR; ++j)
      for (int64_t q = 0; q < K2; ++q) {
        const uint32_t w = bp[static_cast<size_t>((j / kPackNR) * kPackNR * K2 + q * kPackNR + j % kPackNR)];
        if (j >= N) EXPECT_EQ(w, 0u) << "padding column " << j;
        else expect_word(w, b_at(2 * q, j), b_at(2 * q + 1, j), "B t=" + std::to_string(t) + " j=" + std::to_string(j) + " q=" + std::to_string(q));
      }
    // op(A) [M,K] with M = N here: stored [M,K] (kNo) or [K,M] (kYes); element (i, k).
    auto a_at = [&](int64_t i, int64_t k) { return k >= K ? 0.f : (t ? v[k * N + i] : v[i * K + k]); };
    std::vector<uint32_t> ap(packed_a_bf16_words(N, K));
    pack_a_bf16(tr, N, K, v.data(), t ? N : K, ap.data());
    for (int64_t i = 0; i < (N + kPackMR - 1) / kPackMR * kPackMR; ++i)
      for (int64_t q = 0; q < K2; ++q) {
        const uint32_t w = ap[static_cast<size_t>((i / kPackMR) * kPackMR * K2 + q * kPackMR + i % kPackMR)];
        if (i >= N) EXPECT_EQ(w, 0u) << "padding row " << i;
        else expect_word(w, a_at(i, 2 * q), a_at(i, 2 * q + 1), "A t=" + std::to_string(t) + " i=" + std::to_string(i));
      }
  }
}

TEST(Bf16, Conv3x3WeightPackingIsItsDefinition) {
  // Every word of both packings, [panel][tap][pair][row], against the layout's statement in
  // core/conv3x3_bf16.h: the forward's w[m][c][t], the grad-input's w[c][m][8 - t] (outputs C,
  // inputs M), halves (2q, 2q + 1), zero past the outputs and inputs. Odd and ragged sizes, and a
  // buffer prefilled with garbage (every word must be written).
  Rng rng(33);
  for (auto [M, C] : std::vector<std::pair<int64_t, int64_t>>{{1, 1}, {3, 5}, {8, 16}, {13, 17}, {64, 17}, {20, 34}, {7, 8}, {16, 3}}) {
    Tensor w = test::random_tensor<float>({M, C, 3, 3}, rng);
    for (bool flip : {false, true}) {
      const int64_t Mp = flip ? C : M, Cp = flip ? M : C, C2 = (Cp + 1) / 2, panels = (Mp + 7) / 8;
      std::vector<uint32_t> got(static_cast<size_t>(conv3x3_weights_bf16_words(M, C, flip)), 0xDEADBEEFu);
      pack_conv3x3_weights_bf16(w.data(), M, C, flip, got.data());
      ASSERT_EQ(got.size(), static_cast<size_t>(panels * 9 * C2 * 8));
      auto half = [&](int64_t o, int64_t i, int64_t t) -> uint32_t {  // the packed conv's w[o][i][t]
        if (o >= Mp || i >= Cp) return 0u;
        return float_to_bf16(flip ? w[(i * C + o) * 9 + 8 - t] : w[(o * C + i) * 9 + t]);
      };
      size_t k = 0;
      for (int64_t pm = 0; pm < panels; ++pm)
        for (int64_t t = 0; t < 9; ++t)
          for (int64_t q = 0; q < C2; ++q)
            for (int64_t r = 0; r < 8; ++r, ++k)
              ASSERT_EQ(got[k], half(pm * 8 + r, 2 * q, t) | half(pm * 8 + r, 2 * q + 1, t) << 16)
                  << "M " << M << " C " << C << " flip " << flip << " panel " << pm << " tap " << t << " pair " << q << " row " << r;
    }
  }
}

TEST(GemmPackedBf16, WithinTheDerivedBoundWithTailsTransposesBiasAndAccumulate) {
  Rng rng(33);
  double worst_ratio = 0;  // largest error / g_n S seen: > 1 shows the operands really were rounded
  // The fp32 micro-kernel's sweep: M around the 8-row panel, N around the 48-column panel, odd K.
  for (int64_t M : {1, 7, 8, 9, 65})
    for (int64_t N : {1, 47, 48, 49, 100})
      for (int64_t K : {1, 17, 153, 256})
        for (int t = 0; t < 4; ++t) {
          const bool ta = t & 1, tb = t & 2, acc = (M + N + K) % 2;
          Tensor A = test::random_tensor<float>({M, K}, rng), B = test::random_tensor<float>({K, N}, rng);
          Tensor bias = test::random_tensor<float>({M}, rng), C = test::random_tensor<float>({M, N}, rng);
          const Tensor C0 = C.clone();
          Tensor As({ta ? K : M, (ta ? M : K) + 3}), Bs({tb ? N : K, (tb ? K : N) + 5});
          for (int64_t i = 0; i < M; ++i)
            for (int64_t k = 0; k < K; ++k) (ta ? As[k * (M + 3) + i] : As[i * (K + 3) + k]) = A[i * K + k];
          for (int64_t k = 0; k < K; ++k)
            for (int64_t j = 0; j < N; ++j) (tb ? Bs[j * (K + 5) + k] : Bs[k * (N + 5) + j]) = B[k * N + j];
          std::vector<uint32_t> ap(packed_a_bf16_words(M, K)), bp(packed_b_bf16_words(K, N));
          pack_a_bf16(ta ? Trans::kYes : Trans::kNo, M, K, As.data(), As.dim(1), ap.data());
          pack_b_bf16(tb ? Trans::kYes : Trans::kNo, K, N, Bs.data(), Bs.dim(1), bp.data());
          gemm_packed_bf16(M, N, K, ap.data(), bp.data(), C.data(), N, bias.data(), acc);
          for (int64_t i = 0; i < M; ++i)
            for (int64_t j = 0; j < N; ++j) {
              double exact = bias[i] + (acc ? C0[i * N + j] : 0.0), S = std::abs(bias[i]) + (acc ? std::abs(C0[i * N + j]) : 0.0);
              double rounded = exact;  // the same sum over the bf16-rounded operands
              for (int64_t k = 0; k < K; ++k) {
                const double a = A[i * K + k], b = B[k * N + j];
                exact += a * b;
                S += std::abs(a * b);
                rounded += double(round_to_bf16(A[i * K + k])) * round_to_bf16(B[k * N + j]);
              }
              const double n = K + 2, got = C[i * N + j];
              const std::string tag = std::to_string(M) + "x" + std::to_string(N) + "x" + std::to_string(K) + " t=" + std::to_string(t);
              ASSERT_LE(std::abs(got - exact), bf16_bound(S, n)) << tag;
              if (bf16_packed_available()) {
                ASSERT_LE(std::abs(got - rounded), gamma_n(n) * (1 + kU) * (1 + kU) * S) << tag << " (rounded operands)";
                worst_ratio = std::max(worst_ratio, std::abs(got - exact) / (gamma_n(n) * S));
              }
            }
        }
  if (bf16_packed_available()) {
    EXPECT_GT(worst_ratio, 4.0) << "the results look like fp32: were the operands rounded?";
  }
}

using test::ConvCase;

// S = sum |terms| of every output of the forward, grad-input and grad-weight, from the abs values.
void abs_sums(const TensorD& x, const TensorD& w, const TensorD& dy, const ConvCase& c, TensorD& Sy, TensorD& Sdx,
              TensorD& Sdw) {
  auto absd = [](const TensorD& t) {
    TensorD r = t.clone();
    for (int64_t i = 0; i < r.numel(); ++i) r[i] = std::abs(r[i]);
    return r;
  };
  const TensorD ax = absd(x), aw = absd(w), ady = absd(dy);
  Sy = ref::conv2d(ax, aw, static_cast<const TensorD*>(nullptr), c.S, c.S, c.P, c.P);
  TensorD db;
  ref::conv2d_backward(ax, aw, ady, c.S, c.S, c.P, c.P, Sdx, Sdw, db);
}

TEST(Conv2dBf16, ForwardAndBackwardWithinTheDerivedBound) {
  if (!bf16_packed_available()) GTEST_SKIP() << "no AVX512_BF16 kernel in this build: bf16 runs fp32 (tested in Conv2d.*)";
  Rng rng(34);
  // The fp32 convolution sweep plus the event branch's 64 -> 64 shape.
  std::vector<ConvCase> cases = test::conv_cases();
  cases.push_back({1, 64, 24, 20, 64, 3, 1, 1});
  // The direct grad-weight kernel (width >= 16), C a multiple of 16: odd widths (a half pair at
  // each row's end), M not a multiple of 8, several images, more rows than row groups.
  cases.push_back({2, 16, 3, 67, 13, 3, 1, 1});
  cases.push_back({1, 32, 11, 64, 8, 3, 1, 1});
  cases.push_back({2, 16, 9, 66, 70, 3, 1, 1});
  // ...with C % 16 != 0: the remaining channels' columns gathered per pixel pair (R = 1: the
  // event branch's 17 channels, one 16-column block of two-panel tiles; R = 4: 36 -> 48 columns,
  // one 8 x 48 tile; R = 2: 18 -> 32; R = 8 with no whole run: C = 8), odd widths, M ragged.
  cases.push_back({2, 17, 9, 67, 13, 3, 1, 1});
  cases.push_back({1, 17, 12, 256, 64, 3, 1, 1});
  cases.push_back({1, 20, 5, 40, 70, 3, 1, 1});
  cases.push_back({2, 34, 4, 33, 8, 3, 1, 1});
  cases.push_back({1, 8, 6, 18, 16, 3, 1, 1});
  // The direct forward's two chunk widths: 44 runs 48-pixel chunks (8 x 48 tile), 64 and 67 32-pixel
  // ones (8 x 32), 67 with a 3-pixel tail.
  cases.push_back({1, 24, 5, 44, 16, 3, 1, 1});
  for (const auto& c : cases) {
    if (c.H + 2 * c.P < c.K || c.W + 2 * c.P < c.K) continue;
    const Conv2dParams p{c.S, c.S, c.P, c.P};
    Tensor x = test::random_tensor<float>({c.N, c.C, c.H, c.W}, rng), w = test::random_tensor<float>({c.M, c.C, c.K, c.K}, rng);
    Tensor b = test::random_tensor<float>({c.M}, rng);
    Tensor y(conv2d_output_shape(x.shape(), w.shape(), p));
    Tensor dy = test::random_tensor<float>(y.shape(), rng);
    const TensorD xd = x.cast<double>(), wd = w.cast<double>(), dyd = dy.cast<double>(), bd = b.cast<double>();
    const TensorD want = ref::conv2d(xd, wd, &bd, c.S, c.S, c.P, c.P);
    TensorD rdx, rdw, rdb, Sy, Sdx, Sdw;
    ref::conv2d_backward(xd, wd, dyd, c.S, c.S, c.P, c.P, rdx, rdw, rdb);
    abs_sums(xd, wd, dyd, c, Sy, Sdx, Sdw);
    Tensor dx(x.shape()), dw(w.shape()), db({c.M});
    conv2d_forward(x, w, &b, p, y, Precision::kBf16);
    conv2d_backward_input(dy, w, p, dx, Precision::kBf16);
    conv2d_backward_weight(x, dy, p, dw, &db, Precision::kBf16);
    const std::string tag = "N=" + std::to_string(c.N) + " C=" + std::to_string(c.C) + " H=" + std::to_string(c.H) +
                            " W=" + std::to_string(c.W) + " M=" + std::to_string(c.M) + " K=" + std::to_string(c.K) +
                            " S=" + std::to_string(c.S);
    const double n_fwd = c.C * c.K * c.K + 1, n_dx = c.M * c.K * c.K + 1,
                 n_dw = c.N * y.dim(2) * y.dim(3) * (1 + 1.0 / 48) + c.N * y.dim(2) + 16;  // + one add per tile / row, group
    for (int64_t i = 0; i < y.numel(); ++i)
      ASSERT_LE(std::abs(y[i] - want[i]), bf16_bound(Sy[i] + std::abs(b[i / (y.dim(2) * y.dim(3)) % c.M]), n_fwd)) << "y " << tag << " at " << i;
    for (int64_t i = 0; i < dx.numel(); ++i)
      ASSERT_LE(std::abs(dx[i] - rdx[i]), bf16_bound(Sdx[i], n_dx)) << "dx " << tag << " at " << i;
    for (int64_t i = 0; i < dw.numel(); ++i)
      ASSERT_LE(std::abs(dw[i] - rdw[i]), bf16_bound(Sdw[i], n_dw)) << "dw " << tag << " at " << i;
    // The bias gradient is a plain fp32 reduction of dy: as exact as the fp32 path.
    EXPECT_TRUE(test::all_close(db, rdb, 1e-3, 1e-4)) << "db " << tag;
  }
}

TEST(Conv2dBf16, BitIdenticalAcrossThreadCounts) {
  for (int64_t C : {17, 32}) {  // 32: the direct grad-weight kernel (width >= 16)
  Rng rng(35);
  const int64_t W = C == 32 ? 70 : 44;
  Tensor x = test::random_tensor<float>({2, C, 40, W}, rng), w = test::random_tensor<float>({64, C, 3, 3}, rng);
  Tensor dy = test::random_tensor<float>({2, 64, 40, W}, rng);
  auto run = [&](int t) {
    set_num_threads(t);
    Tensor y({2, 64, 40, W}), dw(w.shape()), dx(x.shape());
    conv2d_forward<float>(x, w, nullptr, Conv2dParams::same3x3(), y, Precision::kBf16);
    conv2d_backward_weight<float>(x, dy, Conv2dParams::same3x3(), dw, nullptr, Precision::kBf16);
    conv2d_backward_input(dy, w, Conv2dParams::same3x3(), dx, Precision::kBf16);
    return std::vector<Tensor>{y, dw, dx};
  };
  auto a = run(1), b = run(2), c = run(2);
  set_num_threads(0);
  for (size_t k = 0; k < a.size(); ++k) {
    EXPECT_TRUE(test::all_close(a[k], b[k], 0, 0)) << "C " << C << " output " << k;
    EXPECT_TRUE(test::all_close(b[k], c[k], 0, 0)) << "C " << C << " output " << k;
  }
  }
}

// The inference entry points of the direct kernel: a band of rows, and a list of pixels (the sparse
// event path), give exactly the whole-image call's values there and leave the rest untouched; the
// fused affine is the epilogue's scale * act(acc + b) + shift. Both tile widths (44: 48-pixel
// chunks, 64: 32-pixel ones), an odd channel count (a zero half pair), M not a multiple of 8.
TEST(Conv3x3DirectBf16, RowsAndPixelsEqualTheWholeImage) {
  if (!bf16_packed_available()) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(36);
  for (int64_t W : {44, 64}) {
    const int64_t C = 17, M = 12, H = 7;
    const ConvShape s{C, H, W, 3, 3, 1, 1, 1, 1};
    Tensor x = test::random_tensor<float>({C, H, W}, rng), w = test::random_tensor<float>({M, C, 3, 3}, rng);
    Tensor b = test::random_tensor<float>({M}, rng), sc = test::random_tensor<float>({M}, rng, 0.5, 1.5),
           sh = test::random_tensor<float>({M}, rng);
    const std::vector<uint32_t> wp = pack_conv3x3_weights_bf16(w.data(), M, C);
    OutputStage ep;
    ep.bias = b.data();
    ep.relu = true;
    ep.scale = sc.data();
    ep.shift = sh.data();
    Tensor whole({M, H, W}), raw({M, H, W});
    conv3x3_direct_bf16_rows(x.data(), s, wp, M, ep, 0, H, whole.data());
    conv3x3_direct_bf16(x.data(), s, wp, M, b.data(), true, raw.data());
    for (int64_t i = 0; i < whole.numel(); ++i)
      ASSERT_EQ(whole[i], std::fma(sc[i / (H * W)], raw[i], sh[i / (H * W)])) << "W " << W << " at " << i;
    Tensor band = Tensor::full({M, H, W}, 7.f);
    conv3x3_direct_bf16_rows(x.data(), s, wp, M, ep, 2, 5, band.data());
    std::vector<int32_t> pix;  // runs of several lengths, one longer than a chunk, and lone pixels
    for (int32_t p = 0; p < H * W; ++p)
      if ((p / W == 1 && p % W < 40) || p % 11 == 3 || (p / W == 6 && p % W >= W - 3)) pix.push_back(p);
    Tensor some = Tensor::full({M, H, W}, 7.f);
    conv3x3_direct_bf16_runs(x.data(), s, wp, M, ep, pix, some.data());
    std::vector<bool> listed(static_cast<size_t>(H * W), false);
    for (int32_t p : pix) listed[static_cast<size_t>(p)] = true;
    for (int64_t m = 0; m < M; ++m)
      for (int64_t p = 0; p < H * W; ++p) {
        const int64_t i = m * H * W + p, row = p / W;
        ASSERT_EQ(band[i], row >= 2 && row < 5 ? whole[i] : 7.f) << "band, W " << W << " at " << i;
        ASSERT_EQ(some[i], listed[static_cast<size_t>(p)] ? whole[i] : 7.f) << "pixels, W " << W << " at " << i;
      }
  }
}

// The operand forms training keeps (Bf16Source): bf16 bits, and a per-channel affine over bits or
// floats, give exactly the fp32 entry points' results on the values they describe (the affine
// materialized with affine_channels' fma, the bits widened exactly). Odd C (a zero half pair),
// W >= 16 and C % 16 == 0 for grad-weight, odd W, two images; shift != 0 checks the zero border
// stays zero after the affine.
TEST(Conv2dBf16, SourceFormsEqualTheFloatCalls) {
  if (!bf16_packed_available()) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(37);
  for (auto [C, W] : std::vector<std::pair<int64_t, int64_t>>{{17, 44}, {32, 67}, {16, 64}}) {
    const int64_t N = 2, H = 9, M = 24;
    const Shape xs{N, C, H, W};
    Tensor xf = test::random_tensor<float>(xs, rng), w = test::random_tensor<float>({M, C, 3, 3}, rng);
    Tensor b = test::random_tensor<float>({M}, rng), dyf = test::random_tensor<float>({N, M, H, W}, rng);
    Tensor sc = test::random_tensor<float>({C}, rng, 0.5, 1.5), sh = test::random_tensor<float>({C}, rng, 0.2, 1.0);
    TensorT<uint16_t> xh = TensorT<uint16_t>::empty(xs), dyh = TensorT<uint16_t>::empty(dyf.shape());
    floats_to_bf16(xf.data(), xf.numel(), xh.data());
    floats_to_bf16(dyf.data(), dyf.numel(), dyh.data());
    Tensor xhf(xs), dyhf(dyf.shape()), affh(xs), afff(xs);  // the values the sources describe
    for (int64_t i = 0; i < xhf.numel(); ++i) xhf[i] = bf16_to_float(xh[i]);
    for (int64_t i = 0; i < dyhf.numel(); ++i) dyhf[i] = bf16_to_float(dyh[i]);
    affine_channels(xh.data(), N, C, H * W, sc.data(), sh.data(), affh.data());
    affine_channels(xf.data(), N, C, H * W, sc.data(), sh.data(), afff.data());
    const Conv2dParams p = Conv2dParams::same3x3();
    const std::string tag = "C " + std::to_string(C) + " W " + std::to_string(W);
    struct Form {
      Bf16Source src;
      const Tensor* values;
      const char* name;
    };
    const std::vector<Form> forms{{Bf16Source(xf.data()), &xf, "fp32"},
                                  {Bf16Source(xh.data()), &xhf, "bf16"},
                                  {Bf16Source(xh.data(), sc.data(), sh.data()), &affh, "bf16 affine"},
                                  {Bf16Source(xf.data(), sc.data(), sh.data()), &afff, "fp32 affine"}};
    for (const Form& f : forms) {
      Tensor want(dyf.shape()), got(dyf.shape());
      conv2d_forward(*f.values, w, &b, p, want, Precision::kBf16, /*relu=*/true);
      conv2d_forward_bf16(f.src, xs, w, &b, got, /*relu=*/true);
      EXPECT_TRUE(test::all_close(got, want, 0, 0)) << "forward, " << f.name << ", " << tag;
      if (conv2d_bf16_direct_weight_grad(xs, w.shape(), p)) {
        Tensor dww(w.shape()), dwg(w.shape());
        conv2d_backward_weight<float>(*f.values, dyhf, p, dww, nullptr, Precision::kBf16);
        conv2d_backward_weight_bf16(f.src, Bf16Source(dyh.data()), xs, dwg);
        EXPECT_TRUE(test::all_close(dwg, dww, 0, 0)) << "grad-weight, " << f.name << ", " << tag;
        conv2d_backward_weight_bf16(f.src, Bf16Source(dyf.data()), xs, dwg);  // fp32 dy rounds to the same bits
        EXPECT_TRUE(test::all_close(dwg, dww, 0, 0)) << "grad-weight (fp32 dy), " << f.name << ", " << tag;
      }
    }
    Tensor dxw(xs), dxg(xs);
    conv2d_backward_input(dyhf, w, p, dxw, Precision::kBf16);
    conv2d_backward_input_bf16(Bf16Source(dyh.data()), w, dxg);
    EXPECT_TRUE(test::all_close(dxg, dxw, 0, 0)) << "grad-input, " << tag;
    TensorT<uint16_t> dxh = TensorT<uint16_t>::empty(xs), dxr = TensorT<uint16_t>::empty(xs);
    conv2d_backward_input_bf16(Bf16Source(dyh.data()), w, dxh);
    floats_to_bf16(dxw.data(), dxw.numel(), dxr.data());
    EXPECT_EQ(std::memcmp(dxh.data(), dxr.data(), static_cast<size_t>(dxh.numel()) * 2), 0) << "bf16 grad-input, " << tag;
  }
  // The boundary: a shape the direct path does not take fails with the shapes named.
  Tensor y({1, 4, 8, 8});
  EXPECT_THROW(conv2d_forward_bf16(Bf16Source(y.data()), Shape{1, 4, 8, 8}, Tensor({4, 4, 1, 1}), nullptr, y, false),
               std::runtime_error);
  EXPECT_TRUE(conv2d_bf16_direct_weight_grad(Shape{1, 17, 8, 80}, Shape{4, 17, 3, 3}, Conv2dParams::same3x3()));
  EXPECT_FALSE(conv2d_bf16_direct_weight_grad(Shape{1, 7, 8, 80}, Shape{4, 7, 3, 3}, Conv2dParams::same3x3()));
  EXPECT_FALSE(conv2d_bf16_direct_weight_grad(Shape{1, 16, 8, 12}, Shape{4, 16, 3, 3}, Conv2dParams::same3x3()));
  EXPECT_TRUE(conv2d_bf16_direct_weight_grad(Shape{1, 16, 8, 32}, Shape{4, 16, 3, 3}, Conv2dParams::same3x3()));
}

// The training epilogue: the bf16 bits are exactly the fp32 output rounded, and the per-channel
// sums match double sums of that fp32 output (partials of at most 48 fp32 values: relative error
// far below 1e-6), for odd channel counts, ragged rows and a partial 8-channel panel; BatchNorm's
// statistics from those sums then match batchnorm2d_train_forward's two-pass ones.
TEST(Conv2dBf16, StatsEpilogueRoundsTheOutputAndSumsItsChannels) {
  if (!bf16_packed_available()) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(41);
  for (auto [C, W, M] : std::vector<std::tuple<int64_t, int64_t, int64_t>>{{17, 44, 12}, {16, 64, 16}, {32, 33, 24}}) {
    const int64_t N = 3, H = 7;
    const Shape xs{N, C, H, W};
    const Tensor x = test::random_tensor<float>(xs, rng), w = test::random_tensor<float>({M, C, 3, 3}, rng);
    const Tensor b = test::random_tensor<float>({M}, rng);
    const std::string tag = "C " + std::to_string(C) + " W " + std::to_string(W) + " M " + std::to_string(M);
    Tensor y({N, M, H, W});
    conv2d_forward_bf16(Bf16Source(x.data()), xs, w, &b, y, /*relu=*/true);
    TensorT<uint16_t> want = TensorT<uint16_t>::empty(y.shape()), got = TensorT<uint16_t>::empty(y.shape());
    floats_to_bf16(y.data(), y.numel(), want.data());
    std::vector<double> sums;
    conv2d_forward_bf16_stats(Bf16Source(x.data()), xs, w, &b, got, sums, /*relu=*/true);
    EXPECT_EQ(std::memcmp(got.data(), want.data(), static_cast<size_t>(got.numel()) * 2), 0) << tag;
    ASSERT_EQ(sums.size(), static_cast<size_t>(2 * M));
    const int64_t HW = H * W;
    for (int64_t m = 0; m < M; ++m) {
      double s = 0, q = 0;
      for (int64_t n = 0; n < N; ++n)
        for (int64_t i = 0; i < HW; ++i) {
          const double v = y[(n * M + m) * HW + i];
          s += v, q += v * v;
        }
      EXPECT_NEAR(sums[2 * m], s, 1e-6 * q + 1e-9) << tag << " channel " << m;
      EXPECT_NEAR(sums[2 * m + 1], q, 1e-6 * q) << tag << " channel " << m;
    }
    const Tensor g = test::random_tensor<float>({M}, rng, 0.5, 1.5), be = test::random_tensor<float>({M}, rng);
    Tensor mean({M}), is({M}), sc({M}), sh({M}), rm({M}), rv = Tensor::full({M}, 1.f);
    Tensor mean2({M}), is2({M}), sc2({M}), sh2({M}), rm2({M}), rv2 = Tensor::full({M}, 1.f), none;
    batchnorm2d_train_forward(y, g, be, BatchNormParams{}, none, mean, is, &rm, &rv, nullptr, &sc, &sh);
    batchnorm2d_train_stats(sums.data(), N * HW, g, be, BatchNormParams{}, mean2, is2, &rm2, &rv2, sc2, sh2);
    for (auto [a, e] : {std::pair{&mean2, &mean}, {&is2, &is}, {&sc2, &sc}, {&sh2, &sh}, {&rm2, &rm}, {&rv2, &rv}})
      EXPECT_TRUE(test::all_close(*a, *e, 1e-5, 1e-6)) << tag;
  }
  Tensor gm({4}), bm({4}), m({4}), i({4}), scale({4}), shift({4}), rv = Tensor::full({4}, 1.f);
  const std::vector<double> one(8, 1.0);
  EXPECT_THROW(batchnorm2d_train_stats(one.data(), 1, gm, bm, BatchNormParams{}, m, i, nullptr, &rv, scale, shift),
               std::runtime_error)
      << "one value per channel has no variance";
}

// relu_batchnorm_*_backward writing dz as bf16 bits gives exactly the fp32 dz rounded (and the same
// per-channel gradients): what the direct kernels then read.
TEST(ReluBatchNormBf16, Bf16DzIsTheFloatDzRounded) {
  if (!bf16_packed_available()) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(38);
  const int64_t N = 2, C = 5, H = 6, W = 37;
  Tensor r = test::random_tensor<float>({N, C, H, W}, rng, -1, 1), dy = test::random_tensor<float>(r.shape(), rng);
  for (int64_t i = 0; i < r.numel(); ++i) r[i] = std::max(r[i], 0.f);
  TensorT<uint16_t> rh = TensorT<uint16_t>::empty(r.shape());
  floats_to_bf16(r.data(), r.numel(), rh.data());
  Tensor g = test::random_tensor<float>({C}, rng, 0.5, 1.5), mean = test::random_tensor<float>({C}, rng, 0, 0.5),
         is = test::random_tensor<float>({C}, rng, 0.5, 2);
  Tensor dzf(r.shape()), dg1({C}), db1({C}), dbias1({C}), dg2({C}), db2({C}), dbias2({C});
  TensorT<uint16_t> dzh = TensorT<uint16_t>::empty(r.shape());
  relu_batchnorm_train_backward(rh, dy, g, mean, is, dzf, dg1, db1, &dbias1);
  relu_batchnorm_train_backward(rh, dy, g, mean, is, dzh, dg2, db2, &dbias2);
  for (int64_t i = 0; i < dzf.numel(); ++i) ASSERT_EQ(dzh[i], float_to_bf16(dzf[i])) << "at " << i;
  EXPECT_TRUE(test::all_close(dg1, dg2, 0, 0));
  EXPECT_TRUE(test::all_close(db1, db2, 0, 0));
  EXPECT_TRUE(test::all_close(dbias1, dbias2, 0, 0));
  // dy as bf16 bits (the bf16 grad-input's output): the bits of the fp32 call on dy's values.
  TensorT<uint16_t> dyh = TensorT<uint16_t>::empty(r.shape());
  floats_to_bf16(dy.data(), dy.numel(), dyh.data());
  Tensor dyv(r.shape()), dzf3(r.shape()), dzf4(r.shape());
  for (int64_t i = 0; i < dy.numel(); ++i) dyv[i] = bf16_to_float(dyh[i]);
  TensorT<uint16_t> dzh3 = TensorT<uint16_t>::empty(r.shape()), dzh4 = TensorT<uint16_t>::empty(r.shape());
  relu_batchnorm_train_backward(rh, dyv, g, mean, is, dzf3, dg1, db1, &dbias1);
  relu_batchnorm_train_backward(rh, dyh, g, mean, is, dzf4, dg2, db2, &dbias2);
  EXPECT_TRUE(test::all_close(dzf4, dzf3, 0, 0));
  EXPECT_TRUE(test::all_close(dg1, dg2, 0, 0));
  EXPECT_TRUE(test::all_close(db1, db2, 0, 0));
  EXPECT_TRUE(test::all_close(dbias1, dbias2, 0, 0));
  relu_batchnorm_train_backward(rh, dyv, g, mean, is, dzh3, dg1, db1, static_cast<Tensor*>(nullptr));
  relu_batchnorm_train_backward(rh, dyh, g, mean, is, dzh4, dg2, db2, static_cast<Tensor*>(nullptr));
  EXPECT_EQ(std::memcmp(dzh3.data(), dzh4.data(), static_cast<size_t>(dzh3.numel()) * 2), 0);
}

// Pooling the affine straight from r (the pooled blocks' forward) gives exactly affine_channels
// followed by maxpool2x2_forward: values and argmax, ties included (a zero scale ties every
// window; quantised r ties many), a negative scale (the window's minimum r wins), odd H and W,
// r as fp32 and as bf16 bits.
TEST(ReluBatchNormBf16, AffineMaxpoolEqualsAffineThenMaxpool) {
  Rng rng(41);
  const int64_t N = 2, C = 4, H = 9, W = 39;
  Tensor r = test::random_tensor<float>({N, C, H, W}, rng, -1, 1);
  for (int64_t i = 0; i < r.numel(); ++i) r[i] = std::round(r[i] * 8) / 8;
  TensorT<uint16_t> rh = TensorT<uint16_t>::empty(r.shape());
  floats_to_bf16(r.data(), r.numel(), rh.data());
  const std::vector<float> scale{1.5f, -0.75f, 0.f, 0.3f}, shift{0.1f, -0.2f, 0.5f, 0.f};
  auto check = [&](const auto* src, const char* form) {
    Tensor v({N, C, H, W}), want({N, C, H / 2, W / 2}), got({N, C, H / 2, W / 2});
    TensorT<uint8_t> awant({N, C, H / 2, W / 2}), agot({N, C, H / 2, W / 2});
    affine_channels(src, N, C, H * W, scale.data(), shift.data(), v.data());
    maxpool2x2_forward(v, want, awant);
    affine_maxpool2x2(src, N, C, H, W, scale.data(), shift.data(), got.data(), agot.data());
    EXPECT_EQ(std::memcmp(got.data(), want.data(), static_cast<size_t>(got.numel()) * 4), 0) << form;
    EXPECT_EQ(std::memcmp(agot.data(), awant.data(), static_cast<size_t>(agot.numel())), 0) << form;
  };
  check(r.data(), "fp32 r");
  check(rh.data(), "bf16 r");
}

// The pooled backward that finds the window maxima again from r and the affine gives the bits of
// the one given the forward's argmax, ties included (bf16 r has many, and a zero scale makes
// every window a tie), for r in fp32 and as bf16 bits, odd sizes included.
TEST(ReluBatchNormBf16, PooledBackwardRecomputesTheArgmaxExactly) {
  Rng rng(39);
  const int64_t N = 2, C = 4, H = 7, W = 38;
  Tensor r = test::random_tensor<float>({N, C, H, W}, rng, -1, 1);
  for (int64_t i = 0; i < r.numel(); ++i) r[i] = std::max(std::round(r[i] * 8) / 8, 0.f);  // many ties
  TensorT<uint16_t> rh = TensorT<uint16_t>::empty(r.shape());
  floats_to_bf16(r.data(), r.numel(), rh.data());
  Tensor g = test::random_tensor<float>({C}, rng, 0.5, 1.5), mean = test::random_tensor<float>({C}, rng, 0, 0.5),
         is = test::random_tensor<float>({C}, rng, 0.5, 2), beta = test::random_tensor<float>({C}, rng);
  Tensor scale({C}), shift({C});
  for (int64_t c = 0; c < C; ++c) scale[c] = c == 1 ? 0.f : (c == 2 ? -g[c] * is[c] : g[c] * is[c]), shift[c] = beta[c];
  const Shape ps{N, C, H / 2, W / 2};
  const Tensor gp = test::random_tensor<float>(ps, rng);
  auto check = [&](const auto& rr, const char* form) {
    Tensor y(r.shape()), pooled(ps);
    affine_channels(rr.data(), N, C, H * W, scale.data(), shift.data(), y.data());
    TensorT<uint8_t> am = TensorT<uint8_t>::empty(ps);
    maxpool2x2_forward(y, pooled, am);
    Tensor dz1(r.shape()), dz2(r.shape()), dg1({C}), db1({C}), dbias1({C}), dg2({C}), db2({C}), dbias2({C});
    relu_batchnorm_pool_train_backward(rr, gp, am, g, mean, is, dz1, dg1, db1, &dbias1);
    relu_batchnorm_pool_train_backward(rr, gp, scale, shift, g, mean, is, dz2, dg2, db2, &dbias2);
    EXPECT_TRUE(test::all_close(dz2, dz1, 0, 0)) << form;
    EXPECT_TRUE(test::all_close(dg2, dg1, 0, 0)) << form;
    EXPECT_TRUE(test::all_close(db2, db1, 0, 0)) << form;
    EXPECT_TRUE(test::all_close(dbias2, dbias1, 0, 0)) << form;
  };
  check(r, "fp32 r");
  check(rh, "bf16 r");
}

TEST(Precision, ParsesNamesAndRejectsDoubleBf16) {
  EXPECT_EQ(parse_precision("fp32"), Precision::kFp32);
  EXPECT_EQ(parse_precision("bf16"), Precision::kBf16);
  try {
    parse_precision("fp16", "--precision");
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--precision 'fp16' is not one of fp32, bf16"), std::string::npos) << e.what();
  }
  TensorD x({1, 1, 4, 4}), w({1, 1, 3, 3}), y({1, 1, 4, 4});
  EXPECT_THROW(conv2d_forward<double>(x, w, nullptr, Conv2dParams::same3x3(), y, Precision::kBf16), Error);
}

}  // namespace
}  // namespace evn

namespace evn {
namespace {
TEST(Bf16, Im2colPackingEqualsIm2colThenPack) {
  // Kernel sizes, paddings (including none and more than k/2), widths below, at and above the
  // 16-lane loads and the 48-column panel, tiles starting mid-row: the same words bit for bit.
  Rng rng(36);
  for (auto [C, H, W, k, pad] : std::vector<std::tuple<int64_t, int64_t, int64_t, int64_t, int64_t>>{
           {17, 9, 13, 3, 1}, {1, 5, 1, 3, 1}, {3, 7, 50, 3, 1}, {4, 6, 17, 3, 0}, {2, 8, 33, 5, 2}, {5, 4, 4, 3, 2},
           {64, 12, 20, 3, 1}, {3, 3, 100, 1, 0}, {2, 6, 7, 2, 1}}) {
    const ConvShape s{C, H, W, k, k, 1, 1, pad, pad};
    if (H + 2 * pad < k || W + 2 * pad < k) continue;
    Tensor x = test::random_tensor<float>({C, H, W}, rng);
    const int64_t P = s.P(), K = s.K();
    for (auto [p0, p1] : std::vector<std::pair<int64_t, int64_t>>{{0, P}, {P / 3, P}, {1, std::min<int64_t>(P, 50)}}) {
      if (p1 <= p0) continue;
      std::vector<float> col(static_cast<size_t>(K * (p1 - p0)));
      im2col(x.data(), s, p0, p1, col.data(), p1 - p0);
      std::vector<uint32_t> want(packed_b_bf16_words(K, p1 - p0)), got(want.size(), 0xDEADBEEFu);
      pack_b_bf16(Trans::kNo, K, p1 - p0, col.data(), p1 - p0, want.data());
      pack_b_bf16_im2col(x.data(), s, p0, p1, got.data());
      ASSERT_EQ(got, want) << "C=" << C << " H=" << H << " W=" << W << " k=" << k << " pad=" << pad << " cols " << p0 << ".." << p1;
    }
  }
}
}  // namespace
}  // namespace evn

