// The fast inference path against the training path (fused BN affine, folded 1x1 heads), and the
// sparse event path against the dense one (exactly equal).
#include <gtest/gtest.h>

#include <cmath>

#include "autograd/ops.h"
#include "nn/inference.h"

using namespace evn;
using namespace evn::nn;

namespace {

double max_rel(const Tensor& a, const Tensor& b) {
  EXPECT_EQ(a.shape(), b.shape());
  double m = 0, s = 0;
  for (int64_t i = 0; i < b.numel(); ++i) s = std::max(s, std::abs(static_cast<double>(b[i])));
  for (int64_t i = 0; i < b.numel(); ++i) m = std::max(m, std::abs(static_cast<double>(a[i]) - b[i]));
  return m / std::max(s, 1e-30);
}

double l2_dist(const Tensor& a, const Tensor& b) {
  double d = 0;
  for (int64_t i = 0; i < a.numel(); ++i) d += (static_cast<double>(a[i]) - b[i]) * (static_cast<double>(a[i]) - b[i]);
  return std::sqrt(d);
}

// Non-trivial eval statistics: random running mean/var and affine (some negative scales).
void randomise_bn(Module& m, Rng& rng) {
  for (auto& [name, t] : m.named_buffers()) {
    const bool var = name.find("running_var") != std::string::npos;
    for (int64_t i = 0; i < t->numel(); ++i) (*t)[i] = var ? static_cast<float>(rng.uniform(0.5, 2.0)) : static_cast<float>(0.2 * rng.normal());
  }
  for (auto& [name, p] : m.named_parameters()) {
    Tensor& v = p->var.value();
    if (v.shape().size() == 1 && name.find("bias") == std::string::npos)  // BN gamma
      for (int64_t i = 0; i < v.numel(); ++i) v[i] = static_cast<float>(rng.uniform(-0.5, 1.5));
  }
}

Tensor event_input(Rng& rng, int64_t H, int64_t W, double density) {
  Tensor x({17, H, W});
  for (int64_t p = 0; p < H * W; ++p) {
    if (rng.uniform() >= density) continue;
    for (int64_t c = 0; c < 16; ++c) x[c * H * W + p] = static_cast<float>(rng.normal());
    x[16 * H * W + p] = 1;
  }
  return x;
}

}  // namespace

TEST(FastInference, EventBranchMatchesTheTrainingPath) {
  Rng rng(2);
  EventBranch net(EventBranchOptions(), rng);
  randomise_bn(net, rng);
  net.eval();
  const Tensor x = event_input(rng, 48, 64, 0.3);
  ag::NoGradGuard ng;
  const EventBranchOutput ref = net.forward_all(ag::constant(x.reshape({1, 17, 48, 64})));
  FastEventBranch fast(net);
  const InferenceOutput& o = fast.run(x, false);
  EXPECT_LT(max_rel(o.features, ref.features.value().reshape({128, 6, 8})), 2e-5);
  EXPECT_LT(max_rel(o.logits, ref.logits.value().reshape({65, 6, 8})), 2e-5);
  EXPECT_LT(max_rel(o.descriptors, ref.descriptors.value().reshape({256, 6, 8})), 2e-5);
}

TEST(FastInference, SparseEventPathEqualsDenseExactly) {
  for (Precision prec : {Precision::kFp32, Precision::kBf16}) {
  Rng rng(3);
  EventBranch net(EventBranchOptions(), rng);
  randomise_bn(net, rng);
  net.eval();
  FastEventBranch fast(net, prec);  // bf16: the sparse path packs the same words, so it is exact too
  fast.set_dense_winograd4(false);  // bf16: the sparse path's F(2x2) for l1.1 (the dense default is F(4x4))
  fast.set_band_rows(16);           // the dense path in bands, as on large maps
  for (double density : {0.0, 0.002, 0.05, 0.2, 0.5}) {
    // Clustered events (a blob) and scattered ones.
    Tensor x = event_input(rng, 64, 96, density);
    const InferenceOutput& d = fast.run(x, false);
    const InferenceOutput dense{d.features.clone(), d.logits.clone(), d.descriptors.clone()};  // Tensor copies share storage
    // The sparse path writes only what it computes: poison the reused buffers with another input.
    fast.run(event_input(rng, 64, 96, 0.5), false);
    SparseStats st;
    const InferenceOutput& sp = fast.run(x, true, &st);
    for (const auto& [a, b] : {std::pair{&dense.features, &sp.features}, {&dense.logits, &sp.logits},
                               {&dense.descriptors, &sp.descriptors}}) {
      ASSERT_EQ(a->shape(), b->shape());
      for (int64_t i = 0; i < a->numel(); ++i)
        ASSERT_EQ((*a)[i], (*b)[i]) << precision_name(prec) << " density " << density << " index " << i;
    }
    if (density <= 0.002) {
      EXPECT_LT(st.computed_fraction[0], 0.05) << density;
    }
  }
  }
}

// bf16 inference against fp32 on the same weights and input: close (bf16 operand rounding through
// 12 layers), and not identical (the bf16 kernel really ran).
TEST(FastInference, Bf16IsCloseToFp32AndDistinct) {
  if (effective_precision(Precision::kBf16) != Precision::kBf16) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(8);
  EventBranch net(EventBranchOptions(), rng);
  randomise_bn(net, rng);
  net.eval();
  FastEventBranch f32(net), b16(net, Precision::kBf16);
  const Tensor x = event_input(rng, 48, 64, 0.3);
  const InferenceOutput a = f32.run(x, false), b = b16.run(x, false);
  double num = 0, den = 0;
  for (int64_t i = 0; i < a.descriptors.numel(); ++i) {
    num += (a.descriptors[i] - b.descriptors[i]) * (a.descriptors[i] - b.descriptors[i]);
    den += a.descriptors[i] * a.descriptors[i];
  }
  const double rel = std::sqrt(num / den);
  EXPECT_LT(rel, 0.05);   // a few 2^-8 roundings per layer, growing with depth
  EXPECT_GT(rel, 1e-5);   // but not the fp32 result
}

// Under bf16 the dense path runs l1.0 and l1.1 on F(4x4, 3x3): it really runs (the outputs differ from
// F(2x2)'s), and its rounding stays far below bf16's (the distance to F(2x2) is a small part of the
// distance to fp32). fp32 never uses it.
TEST(FastInference, Bf16DenseFirstLayersOnWinograd4) {
  if (effective_precision(Precision::kBf16) != Precision::kBf16) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(21);
  EventBranch net(EventBranchOptions(), rng);
  randomise_bn(net, rng);
  net.eval();
  FastEventBranch f32(net), b16(net, Precision::kBf16);
  EXPECT_FALSE(f32.dense_winograd4());
  ASSERT_TRUE(b16.dense_winograd4());
  const Tensor x = event_input(rng, 64, 96, 0.5);
  const Tensor ref = f32.run(x, false).logits.clone(), f4 = b16.run(x, false).logits.clone();
  b16.set_dense_winograd4(false);
  EXPECT_FALSE(b16.dense_winograd4());
  const Tensor f2 = b16.run(x, false).logits.clone();
  int64_t differ = 0;
  for (int64_t i = 0; i < ref.numel(); ++i) differ += f4[i] != f2[i];
  EXPECT_GT(differ, 0);
  const double d42 = l2_dist(f4, f2), d2r = l2_dist(f2, ref);
  EXPECT_LT(d42, 0.25 * d2r) << "F(4x4) against F(2x2) " << d42 << ", bf16 against fp32 " << d2r;
  // Turned back on, the same bits as before.
  b16.set_dense_winograd4(true);
  const Tensor again = b16.run(x, false).logits;
  for (int64_t i = 0; i < ref.numel(); ++i) ASSERT_EQ(again[i], f4[i]) << i;
}

// Centred bf16 rounding (set_centred, default on) brings both networks' bf16 outputs closer to
// fp32 on random weights, whose deep channels ride on offsets 10x their spread; off, the plain bits.
TEST(FastInference, CentredBf16IsCloserToFp32) {
  if (effective_precision(Precision::kBf16) != Precision::kBf16) GTEST_SKIP() << "no AVX512_BF16 kernel in this build";
  Rng rng(61);
  {
    EventBranch net(EventBranchOptions(), rng);
    randomise_bn(net, rng);
    net.eval();
    FastEventBranch f32(net), b16(net, Precision::kBf16);
    ASSERT_TRUE(b16.centred());
    const Tensor x = event_input(rng, 64, 96, 0.3);
    for (bool sparse : {false, true}) {
      const Tensor ref = f32.run(x, sparse).logits.clone(), c = b16.run(x, sparse).logits.clone();
      b16.set_centred(false);
      const Tensor p = b16.run(x, sparse).logits.clone();
      b16.set_centred(true);
      EXPECT_LT(l2_dist(c, ref), 0.7 * l2_dist(p, ref)) << "event branch, sparse " << sparse;
      const Tensor again = b16.run(x, sparse).logits;
      for (int64_t i = 0; i < c.numel(); ++i) ASSERT_EQ(again[i], c[i]) << i;
    }
  }
  {
    SuperPoint net(rng);
    net.eval();
    FastSuperPoint f32(net), b16(net, Precision::kBf16);
    ASSERT_TRUE(b16.centred());
    Tensor x({1, 96, 128});
    for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(rng.uniform());
    const Tensor ref = f32.run(x).logits.clone(), c = b16.run(x).logits.clone();
    b16.set_centred(false);
    const Tensor p = b16.run(x).logits.clone();
    EXPECT_LT(l2_dist(c, ref), 0.5 * l2_dist(p, ref)) << "SuperPoint";
  }
}

// The dense path's bands (l1.0, l1.1 and its pool a band of rows at a time) equal the whole map
// bit for bit: both precisions, both Winograd forms of l1.1 under bf16, bands that do not divide
// the height, a band taller than the map.
TEST(FastInference, EventBranchBandsEqualTheWholeMap) {
  for (Precision prec : {Precision::kFp32, Precision::kBf16}) {
    Rng rng(23);
    EventBranch net(EventBranchOptions(), rng);
    randomise_bn(net, rng);
    net.eval();
    FastEventBranch fast(net, prec);
    const Tensor x = event_input(rng, 56, 80, 0.6);
    for (bool f4 : {true, false}) {
      fast.set_dense_winograd4(f4);
      fast.set_band_rows(0);
      const InferenceOutput& w = fast.run(x, false);
      const InferenceOutput whole{w.features.clone(), w.logits.clone(), w.descriptors.clone()};
      for (int64_t rows : {4, 12, 16, 64}) {
        fast.set_band_rows(rows);
        const InferenceOutput& b = fast.run(x, false);
        for (const auto& [u, v] : {std::pair{&whole.features, &b.features}, {&whole.logits, &b.logits},
                                   {&whole.descriptors, &b.descriptors}}) {
          ASSERT_EQ(u->shape(), v->shape());
          for (int64_t i = 0; i < u->numel(); ++i)
            ASSERT_EQ((*u)[i], (*v)[i]) << precision_name(prec) << " F(4x4) " << f4 << " rows " << rows << " index " << i;
        }
      }
    }
  }
  EventBranch net(EventBranchOptions(), *std::make_unique<Rng>(1));
  FastEventBranch fast(net);
  EXPECT_THROW(fast.set_band_rows(6), std::exception);
  EXPECT_THROW(fast.set_band_rows(-4), std::exception);
}

// load() (an EMA teacher's weights each step) equals a network built from the new weights, bit for
// bit, in both precisions and in both paths, with the buffers of a run on the old weights reused.
TEST(FastInference, LoadEqualsAFreshNetwork) {
  for (Precision prec : {Precision::kFp32, Precision::kBf16}) {
    Rng rng(11);
    EventBranch a(EventBranchOptions(), rng), b(EventBranchOptions(), rng);
    randomise_bn(a, rng);
    randomise_bn(b, rng);
    a.eval();
    b.eval();
    const Tensor x = event_input(rng, 48, 64, 0.1);
    FastEventBranch reloaded(a, prec);
    const InferenceOutput before = reloaded.run(x, true);
    const Tensor old_logits = before.logits.clone();
    reloaded.load(b, prec);
    FastEventBranch fresh(b, prec);
    for (bool sparse : {false, true}) {
      const InferenceOutput r = reloaded.run(x, sparse);
      const Tensor rl = r.logits.clone(), rd = r.descriptors.clone();
      const InferenceOutput& f = fresh.run(x, sparse);
      for (int64_t i = 0; i < rl.numel(); ++i) ASSERT_EQ(rl[i], f.logits[i]) << precision_name(prec) << " logit " << i;
      for (int64_t i = 0; i < rd.numel(); ++i) ASSERT_EQ(rd[i], f.descriptors[i]) << precision_name(prec) << " desc " << i;
    }
    EXPECT_GT(max_rel(old_logits, fresh.run(x, false).logits), 1e-3) << "the two weight sets must differ";
  }
}

// No events at all on a larger sensor: every backbone layer stays sparse (only the image border,
// where the constant meets the zero padding, is computed) and the output is filled in at the end.
TEST(FastInference, EmptyInputStaysSparseToTheEnd) {
  Rng rng(5);
  EventBranch net(EventBranchOptions(), rng);
  randomise_bn(net, rng);
  net.eval();
  FastEventBranch fast(net);
  const Tensor x({17, 256, 256});
  const InferenceOutput& d = fast.run(x, false);
  const InferenceOutput dense{d.features.clone(), d.logits.clone(), d.descriptors.clone()};
  fast.run(event_input(rng, 256, 256, 0.5), false);  // stale buffers
  SparseStats st;
  const InferenceOutput& sp = fast.run(x, true, &st);
  EXPECT_LT(st.computed_fraction[7], 0.7);
  for (int64_t i = 0; i < dense.features.numel(); ++i) ASSERT_EQ(dense.features[i], sp.features[i]) << i;
  for (int64_t i = 0; i < dense.descriptors.numel(); ++i) ASSERT_EQ(dense.descriptors[i], sp.descriptors[i]) << i;
}

TEST(FastInference, SuperPointMatchesTheTrainingPath) {
  Rng rng(4);
  SuperPoint net(rng);
  Tensor x({1, 40, 56});
  for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(rng.uniform());
  ag::NoGradGuard ng;
  const SuperPointOutput ref = net.forward_all(ag::constant(x.reshape({1, 1, 40, 56})));
  FastSuperPoint fast(net);
  const InferenceOutput& o = fast.run(x);
  EXPECT_LT(max_rel(o.logits, ref.logits.value().reshape({65, 5, 7})), 1e-5);
  EXPECT_LT(max_rel(o.descriptors, ref.descriptors.value().reshape({256, 5, 7})), 1e-5);
  // The same keypoints through the extractor.
  Tensor img({40, 56});
  std::copy_n(x.data(), x.numel(), img.data());
  KeypointOptions ko;
  ko.top_k = 30;
  const Features a = extract_superpoint(net, img, ko), b = extract_superpoint(fast, img, ko);
  {  // Features own their data: a second run of the same fast network leaves the first result alone.
    const Tensor before = b.logits.clone();
    Tensor other({40, 56});
    for (int64_t i = 0; i < other.numel(); ++i) other[i] = static_cast<float>(rng.uniform());
    extract_superpoint(fast, other, ko);
    for (int64_t i = 0; i < before.numel(); ++i) ASSERT_EQ(b.logits[i], before[i]) << i;
  }
  ASSERT_EQ(a.kp.keypoints.shape(), b.kp.keypoints.shape());
  int same = 0;
  for (int64_t i = 0; i < a.kp.keypoints.numel(); ++i) same += a.kp.keypoints[i] == b.kp.keypoints[i];
  EXPECT_GE(same, a.kp.keypoints.numel() - 4);  // near-ties may swap order
}

// Banded full-resolution layers: every band size gives the unbanded outputs bit for bit, in fp32
// and bf16 (bands of 4 rows, sizes that do not divide the height, one band for all), and on an
// image whose half-resolution window is taller than the image.
TEST(FastInference, SuperPointBandsEqualTheWholeImage) {
  for (Precision prec : {Precision::kFp32, Precision::kBf16})
  for (const auto& [H, W] : {std::pair<int64_t, int64_t>{40, 48}, {8, 24}}) {
    Rng rng(9);
    SuperPoint net(rng);
    FastSuperPoint fast(net, prec);
    Tensor x({1, H, W});
    for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(rng.uniform());
    fast.set_band_rows(0);
    const InferenceOutput& w = fast.run(x);
    const InferenceOutput whole{w.features.clone(), w.logits.clone(), w.descriptors.clone()};
    for (int64_t band : {4, 12, 16, 28, 64}) {
      fast.set_band_rows(band);
      const InferenceOutput& b = fast.run(x);
      for (const auto& [p, q] : {std::pair{&whole.features, &b.features}, {&whole.logits, &b.logits},
                                 {&whole.descriptors, &b.descriptors}})
        for (int64_t i = 0; i < p->numel(); ++i)
          ASSERT_EQ((*p)[i], (*q)[i]) << precision_name(prec) << " " << H << "x" << W << " band " << band << " index " << i;
    }
  }
  Rng rng(1);
  SuperPoint net(rng);
  FastSuperPoint fast(net);
  EXPECT_THROW(fast.set_band_rows(3), Error);
  EXPECT_THROW(fast.set_band_rows(6), Error);
}
