// Stage-1 losses: hand-computed values and double-precision gradchecks (METHOD.md B 3.2-3.4).
#include <gtest/gtest.h>

#include <cmath>

#include "tests/common/gradcheck.h"
#include "train/pretrain_losses.h"

using namespace evn;
using namespace evn::train;
using ag::VarD;

namespace {

TensorD rnd(const Shape& s, uint64_t seed) {
  Rng rng(seed);
  return test::random_tensor<double>(s, rng);
}

TensorD mask_of(int64_t B, int64_t Hc, int64_t Wc, std::initializer_list<int> on) {
  TensorD m({B, 1, Hc, Wc});
  for (int i : on) m[i] = 1;
  return m;
}

}  // namespace

TEST(PretrainLosses, EventCellMask) {
  TensorD px({1, 1, 16, 24});
  px[(9) * 24 + 17] = 1;  // pixel (17, 9) -> cell (1, 2)
  const TensorD m = event_cell_mask(px);
  ASSERT_EQ(m.shape(), (Shape{1, 1, 2, 3}));
  for (int i = 0; i < 6; ++i) EXPECT_EQ(m[i], i == 5 ? 1.0 : 0.0);
}

TEST(PretrainLosses, LatentL2ByHandAndGradcheck) {
  TensorD s({1, 2, 1, 2}), t({1, 2, 1, 2});
  // cells 0 and 1, channels 0 and 1; only cell 0 masked: ((1-0)^2 + (3-1)^2) / (1 cell x 2 channels)
  s[0] = 1, s[1] = 5, s[2] = 3, s[3] = -4;
  t[0] = 0, t[1] = 0, t[2] = 1, t[3] = 0;
  EXPECT_NEAR(latent_l2_loss(VarD(s), t, mask_of(1, 1, 2, {0})).value()[0], 2.5, 1e-12);
  const TensorD tt = rnd({2, 3, 2, 3}, 1), m = mask_of(2, 2, 3, {0, 2, 5, 7, 8});
  EXPECT_TRUE(test::gradcheck([&](auto& v) { return latent_l2_loss(v[0], tt, m); }, {rnd({2, 3, 2, 3}, 2)}));
}

TEST(PretrainLosses, ScoreKlByHandAndGradcheck) {
  const int C = 65;
  TensorD zs({1, C, 1, 2}), zt({1, C, 1, 2});
  Rng rng(5);
  for (int64_t i = 0; i < zs.numel(); ++i) zs[i] = rng.normal(), zt[i] = 3 * rng.normal();
  const TensorD m = mask_of(1, 1, 2, {1});
  for (double tau : {1.0, 2.0}) {
    // Direct: tau^2 KL(p_t || q_s) in cell 1 only.
    double lse_t = 0, lse_s = 0;
    for (int c = 0; c < C; ++c) lse_t += std::exp(zt[c * 2 + 1] / tau), lse_s += std::exp(zs[c * 2 + 1] / tau);
    lse_t = std::log(lse_t), lse_s = std::log(lse_s);
    double kl = 0;
    for (int c = 0; c < C; ++c) {
      const double lp = zt[c * 2 + 1] / tau - lse_t, lq = zs[c * 2 + 1] / tau - lse_s;
      kl += std::exp(lp) * (lp - lq);
    }
    EXPECT_NEAR(score_kl_loss(VarD(zs), zt, m, tau).value()[0], tau * tau * kl, 1e-10) << tau;
  }
  EXPECT_NEAR(score_kl_loss(VarD(zt), zt, m).value()[0], 0.0, 1e-12);  // identical distributions
  // Large logits: log-sum-exp keeps it finite.
  TensorD big = zt;
  for (int64_t i = 0; i < big.numel(); ++i) big[i] *= 300;
  EXPECT_TRUE(std::isfinite(score_kl_loss(VarD(big), zt, m).value()[0]));
  const TensorD t2 = rnd({2, 65, 2, 2}, 3), m2 = mask_of(2, 2, 2, {0, 3, 5});
  EXPECT_TRUE(test::gradcheck([&](auto& v) { return score_kl_loss(v[0], t2, m2, 2.0); }, {rnd({2, 65, 2, 2}, 4)}));
}

TEST(PretrainLosses, HingeHardestNegativeByHandAndGradcheck) {
  // Three cells in a row, radius 1: cell 0's only negative is cell 2 (and back); cell 1 has none.
  // 2-d unit descriptors at angles: student a_i, teacher b_j; s = cos(a_i - b_j).
  const double as[3] = {0.0, 1.0, 2.0}, bs[3] = {0.3, 1.0, 0.5};
  TensorD ds({1, 2, 1, 3}), dt({1, 2, 1, 3});
  for (int i = 0; i < 3; ++i) {
    ds[i] = std::cos(as[i]), ds[3 + i] = std::sin(as[i]);
    dt[i] = std::cos(bs[i]), dt[3 + i] = std::sin(bs[i]);
  }
  auto s = [&](int i, int j) { return std::cos(as[i] - bs[j]); };
  const double l0 = 1 - s(0, 0) + std::max(0.0, std::max(s(0, 2), s(2, 0)) - 0.2);
  const double l1 = 1 - s(1, 1);
  const double l2 = 1 - s(2, 2) + std::max(0.0, std::max(s(2, 0), s(0, 2)) - 0.2);
  const TensorD m = mask_of(1, 1, 3, {0, 1, 2});
  EXPECT_NEAR(descriptor_hinge_loss(VarD(ds), dt, m).value()[0], (l0 + l1 + l2) / 3, 1e-12);
  // Radius 0: every other cell is a candidate, in both directions.
  double r0 = 0;
  for (int i = 0; i < 3; ++i) {
    double neg = -1;
    for (int j = 0; j < 3; ++j)
      if (j != i) neg = std::max({neg, s(i, j), s(j, i)});
    r0 += 1 - s(i, i) + std::max(0.0, neg - 0.2);
  }
  EXPECT_NEAR(descriptor_hinge_loss(VarD(ds), dt, m, 0.2, 0).value()[0], r0 / 3, 1e-12);
  EXPECT_NEAR(descriptor_hinge_loss(VarD(ds), dt, mask_of(1, 1, 3, {0}), 0.2, 0).value()[0], 1 - s(0, 0), 1e-12)
      << "a lone masked cell has no negatives";
  // Gradcheck on normalised random descriptors (the hardest negatives fixed by the values).
  const TensorD t = rnd({2, 8, 3, 3}, 7), mm = mask_of(2, 3, 3, {0, 1, 2, 4, 8, 9, 11, 13, 17});
  TensorD tn = t;
  for (int64_t b = 0; b < 2; ++b)
    for (int64_t p = 0; p < 9; ++p) {
      double n = 0;
      for (int64_t c = 0; c < 8; ++c) n += t[(b * 8 + c) * 9 + p] * t[(b * 8 + c) * 9 + p];
      for (int64_t c = 0; c < 8; ++c) tn[(b * 8 + c) * 9 + p] = t[(b * 8 + c) * 9 + p] / std::sqrt(n);
    }
  EXPECT_TRUE(test::gradcheck(
      [&](auto& v) { return descriptor_hinge_loss(ag::l2_normalize_channels(v[0]), tn, mm, 0.2, 1); },
      {rnd({2, 8, 3, 3}, 8)}));
}

// The one-op hinge against its definition written out pair by pair (every masked pair, Chebyshev
// radius, both directions), on random maps with partial masks, radii 0-2 and a margin that leaves
// some negatives inactive; its gradient against the same definition's, differentiated by hand
// (d(1 - s_ii) = -t_i, d relu(s - margin) = t_j of the pair chosen); float (the vector scans)
// close to both.
TEST(PretrainLosses, HingeEqualsItsPairwiseDefinition) {
  const int64_t B = 3, D = 5, Hc = 6, Wc = 7, P = Hc * Wc;
  Rng rng(21);
  const TensorD ds = rnd({B, D, Hc, Wc}, 22), dt = rnd({B, D, Hc, Wc}, 23);
  TensorD m({B, 1, Hc, Wc});
  for (int64_t i = 0; i < m.numel(); ++i) m[i] = rng.uniform() < 0.7 ? 1 : 0;
  m[2 * P / 3 + 1] = 0;
  for (int radius : {0, 1, 2})
    for (double margin : {0.2, 1.5}) {
      double loss = 0, n = 0;
      TensorD grad({B, D, Hc, Wc});
      auto s = [&](int64_t b, int64_t i, int64_t j) {  // d_i . t_j in image b
        double v = 0;
        for (int64_t k = 0; k < D; ++k) v += ds[(b * D + k) * P + i] * dt[(b * D + k) * P + j];
        return v;
      };
      for (int64_t b = 0; b < B; ++b)
        for (int64_t i = 0; i < P; ++i) {
          if (m[b * P + i] == 0) continue;
          n += 1;
          loss += 1 - s(b, i, i);
          for (int64_t k = 0; k < D; ++k) grad[(b * D + k) * P + i] -= dt[(b * D + k) * P + i];
          double best = -INFINITY;
          int64_t r = -1, c = -1;
          for (int64_t j = 0; j < P; ++j) {
            if (m[b * P + j] == 0 || std::max(std::abs(i / Wc - j / Wc), std::abs(i % Wc - j % Wc)) <= radius) continue;
            if (s(b, i, j) > best) best = s(b, i, j), r = i, c = j;
            if (s(b, j, i) > best) best = s(b, j, i), r = j, c = i;
          }
          if (r >= 0 && best - margin > 0) {
            loss += best - margin;
            for (int64_t k = 0; k < D; ++k) grad[(b * D + k) * P + r] += dt[(b * D + k) * P + c];
          }
        }
      VarD v(ds, true);
      VarD l = descriptor_hinge_loss(v, dt, m, margin, radius);
      EXPECT_NEAR(l.value()[0], loss / n, 1e-12) << "radius " << radius << " margin " << margin;
      l.backward();
      for (int64_t i = 0; i < grad.numel(); ++i)
        ASSERT_NEAR(v.grad()[i], grad[i] / n, 1e-12) << "radius " << radius << " margin " << margin << " index " << i;
      Tensor df({B, D, Hc, Wc}), tf({B, D, Hc, Wc}), mf({B, 1, Hc, Wc});
      for (int64_t i = 0; i < ds.numel(); ++i) df[i] = static_cast<float>(ds[i]), tf[i] = static_cast<float>(dt[i]);
      for (int64_t i = 0; i < m.numel(); ++i) mf[i] = static_cast<float>(m[i]);
      ag::Var vf(df, true);  // float: the vector scans choose the same pairs
      ag::Var lf = descriptor_hinge_loss(vf, tf, mf, margin, radius);
      EXPECT_NEAR(lf.value()[0], loss / n, 1e-5);
      lf.backward();
      for (int64_t i = 0; i < grad.numel(); ++i) ASSERT_NEAR(vf.grad()[i], grad[i] / n, 1e-6) << "float, index " << i;
    }
}

TEST(PretrainLosses, EiNexusScoreMseByHandAndGradcheck) {
  // One cell; student logits all 0 (every score 1/65); teacher channel 10 at 100 (score ~1 at
  // pixel (2, 1) of the cell, the others ~0). All 64 pixels masked.
  TensorD zs({1, 65, 1, 1}), zt({1, 65, 1, 1}), pm({1, 1, 8, 8});
  zt[10] = 100;
  for (int64_t i = 0; i < 64; ++i) pm[i] = 1;
  const double q = 1.0 / 65, expect = ((1 - q) * (1 - q) + 63 * q * q) / 64;
  EXPECT_NEAR(score_mse_loss(VarD(zs), zt, pm).value()[0], expect, 1e-12);
  // Only pixel (2, 1) (channel 10 = 8 x 1 + 2) masked: (1 - 1/65)^2.
  TensorD one({1, 1, 8, 8});
  one[1 * 8 + 2] = 1;
  EXPECT_NEAR(score_mse_loss(VarD(zs), zt, one).value()[0], (1 - q) * (1 - q), 1e-12);
  Rng rng(9);
  TensorD m2({2, 1, 16, 8});
  for (int64_t i = 0; i < m2.numel(); ++i) m2[i] = rng.uniform() < 0.3;
  const TensorD t2 = rnd({2, 65, 2, 1}, 6);
  EXPECT_TRUE(test::gradcheck([&](auto& v) { return score_mse_loss(v[0], t2, m2); }, {rnd({2, 65, 2, 1}, 7)}));
}

TEST(PretrainLosses, EiNexusDescriptorMaeByHandAndGradcheck) {
  // Constant maps upsample to the same constant: student (1,1,1,1) -> 0.5 each after
  // normalisation; teacher (3,0,0,0) -> (1,0,0,0); |diff| = 0.5 in every channel.
  TensorD ds({1, 4, 2, 2}), dt({1, 4, 2, 2}), pm({1, 1, 16, 16});
  for (int64_t i = 0; i < 16; ++i) ds[i] = 1;
  for (int64_t i = 0; i < 4; ++i) dt[i] = 3;
  pm[5] = pm[100] = pm[255] = 1;
  EXPECT_NEAR(descriptor_mae_loss(VarD(ds), dt, pm).value()[0], 0.5, 1e-12);
  // Bilinear x8 with align_corners = False: pixel x = 4 of a 2-cell row sits at source
  // (4 + 0.5) / 8 - 0.5 = 0.0625, between cells 0 and 1; pixels x < 4 clamp to cell 0.
  TensorD s1({1, 2, 1, 2}), t1({1, 2, 1, 2}), p1({1, 1, 8, 16});
  s1[0] = 1, s1[1] = 0, s1[2] = 0, s1[3] = 1;  // cell 0 = (1, 0), cell 1 = (0, 1)
  t1[0] = 1, t1[1] = 1, t1[2] = 0, t1[3] = 0;  // the teacher (1, 0) everywhere
  p1[4] = 1;
  const double w = 0.0625, a = 1 - w, b = w, n = std::sqrt(a * a + b * b);
  EXPECT_NEAR(descriptor_mae_loss(VarD(s1), t1, p1).value()[0], (std::abs(a / n - 1) + b / n) / 2, 1e-12);
  p1[4] = 0, p1[2] = 1;  // clamped: exactly cell 0, no error
  EXPECT_NEAR(descriptor_mae_loss(VarD(s1), t1, p1).value()[0], 0.0, 1e-12);
  // The subsample takes evenly spaced event pixels: all pixels and a 2-pixel subsample differ.
  Rng rng(4);
  TensorD m2({2, 1, 16, 8});
  for (int64_t i = 0; i < m2.numel(); ++i) m2[i] = rng.uniform() < 0.3;
  const TensorD t2 = rnd({2, 3, 2, 1}, 8), s2 = rnd({2, 3, 2, 1}, 9);
  EXPECT_NE(descriptor_mae_loss(VarD(s2), t2, m2).value()[0], descriptor_mae_loss(VarD(s2), t2, m2, 2).value()[0]);
  EXPECT_TRUE(test::gradcheck([&](auto& v) { return descriptor_mae_loss(v[0], t2, m2); }, {s2}));
  EXPECT_TRUE(test::gradcheck([&](auto& v) { return descriptor_mae_loss(v[0], t2, m2, 5); }, {s2}));
}
