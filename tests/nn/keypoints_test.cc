// Keypoint post-processing: score-map layout, NMS against direct loops, detection rules,
// LightGlue descriptor sampling, and the two extractors end to end.
#include <gtest/gtest.h>

#include <cmath>

#include "core/error.h"
#include "nn/keypoints.h"

using namespace evn;
using namespace evn::nn;

TEST(Keypoints, ScoreMapChannelOrderIsPixelShuffle) {
  const int64_t h = 3, w = 4;
  Tensor lg({65, h, w});  // zeros: uniform softmax 1/65
  lg[((8 * 5 + 2) * h + 1) * w + 3] = 10;  // cell (1, 3), dy 5, dx 2
  const Tensor s = score_map(lg);
  ASSERT_EQ(s.shape(), (Shape{24, 32}));
  int64_t best = 0;
  for (int64_t i = 0; i < s.numel(); ++i)
    if (s[i] > s[best]) best = i;
  EXPECT_EQ(best / 32, 8 * 1 + 5);
  EXPECT_EQ(best % 32, 8 * 3 + 2);
  EXPECT_NEAR(s[best], std::exp(10.f) / (std::exp(10.f) + 64), 1e-6);
  EXPECT_NEAR(s[0], 1.0 / 65, 1e-7);
}

TEST(Keypoints, NmsMatchesDirectLoopsWithTies) {
  Rng rng(3);
  // Maps narrower and shorter than the window too (every column and row a border one).
  for (const auto& hw : std::vector<std::pair<int64_t, int64_t>>{{37, 53}, {3, 70}, {70, 2}, {1, 1}, {9, 9}, {64, 33}})
    for (int r : {0, 1, 2, 4}) {
      Tensor s({hw.first, hw.second});
      for (int64_t i = 0; i < s.numel(); ++i) s[i] = std::floor(static_cast<float>(rng.uniform()) * 6) / 6;  // many ties
      const Tensor a = simple_nms(s, r), b = simple_nms_reference(s, r);
      for (int64_t i = 0; i < s.numel(); ++i)
        ASSERT_EQ(a[i], b[i]) << hw.first << "x" << hw.second << " radius " << r << " index " << i;
    }
}

TEST(Keypoints, DetectBorderTopKOrderAndThreshold) {
  Tensor s({40, 40});
  s[2 * 40 + 20] = 0.9f;   // inside the 4-pixel border: removed
  s[20 * 40 + 20] = 0.5f;
  s[10 * 40 + 30] = 0.7f;
  s[30 * 40 + 10] = 0.7f;  // ties with the one above: raster order decides
  s[21 * 40 + 21] = 0.4f;  // suppressed by (20, 20) within radius 4
  s[30 * 40 + 30] = 0.05f;
  KeypointOptions o;
  o.top_k = 3;
  const Keypoints k = detect(s, o);
  ASSERT_EQ(k.keypoints.shape()[0], 3);
  const float want[3][3] = {{30, 10, 0.7f}, {10, 30, 0.7f}, {20, 20, 0.5f}};
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(k.keypoints[2 * i], want[i][0]) << i;
    EXPECT_EQ(k.keypoints[2 * i + 1], want[i][1]) << i;
    EXPECT_FLOAT_EQ(k.scores[i], want[i][2]) << i;
  }
  o.top_k = 0;
  o.threshold = 0.1f;
  EXPECT_EQ(detect(s, o).keypoints.shape()[0], 3);
}

// Linear ramps are sampled exactly by bilinear interpolation: the sampled (u, v) recovered from a
// normalised [u, v, 1000] descriptor is LightGlue's map coordinate of the keypoint.
TEST(Keypoints, DescriptorSamplingFollowsLightGlue) {
  const int64_t h = 6, w = 9;
  Tensor d({3, h, w});
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      d[(0 * h + y) * w + x] = static_cast<float>(x);
      d[(1 * h + y) * w + x] = static_cast<float>(y);
      d[(2 * h + y) * w + x] = 1000;
    }
  Tensor kp({3, 2});
  const float pts[3][2] = {{12, 9}, {40, 30}, {3.5f, 3.5f}};
  for (int i = 0; i < 3; ++i) kp[2 * i] = pts[i][0], kp[2 * i + 1] = pts[i][1];
  const double pl = 2, pt = 1;
  const Tensor out = sample_descriptors(d, kp, pl, pt);
  for (int i = 0; i < 3; ++i) {
    const double u = (pts[i][0] + pl - 3.5) * (w - 1) / (8.0 * w - 4.5), v = (pts[i][1] + pt - 3.5) * (h - 1) / (8.0 * h - 4.5);
    EXPECT_NEAR(1000.0 * out[3 * i] / out[3 * i + 2], u, 1e-3) << i;
    EXPECT_NEAR(1000.0 * out[3 * i + 1] / out[3 * i + 2], v, 1e-3) << i;
    EXPECT_NEAR(std::hypot(out[3 * i], out[3 * i + 1], out[3 * i + 2]), 1.0, 1e-5);
  }
}

TEST(Keypoints, ExtractorsUnpadAndRespectTheEventMask) {
  Rng rng(5);
  SuperPoint sp(rng);
  Tensor img({60, 84});  // not multiples of 8: padded to 64x88, outputs unpadded
  for (int64_t i = 0; i < img.numel(); ++i) img[i] = static_cast<float>(rng.uniform());
  KeypointOptions o;
  o.top_k = 50;
  const Features f = extract_superpoint(sp, img, o);
  EXPECT_EQ(f.score_map.shape(), (Shape{60, 84}));
  EXPECT_EQ(f.logits.shape(), (Shape{65, 8, 11}));
  EXPECT_EQ(f.descriptor_map.shape(), (Shape{256, 8, 11}));
  ASSERT_EQ(f.kp.keypoints.shape()[0], 50);
  for (int64_t i = 0; i < 50; ++i) {
    EXPECT_GE(f.kp.keypoints[2 * i], 4);
    EXPECT_LT(f.kp.keypoints[2 * i], 80);
    EXPECT_GE(f.kp.keypoints[2 * i + 1], 4);
    EXPECT_LT(f.kp.keypoints[2 * i + 1], 56);
    double n = 0;
    for (int64_t c = 0; c < 256; ++c) n += f.kp.descriptors[i * 256 + c] * f.kp.descriptors[i * 256 + c];
    EXPECT_NEAR(n, 1.0, 1e-4);
  }
  EventBranch eb(EventBranchOptions(), rng);
  Tensor in({17, 40, 48});
  for (int64_t i = 0; i < 16 * 40 * 48; ++i) in[i] = static_cast<float>(rng.normal());
  // Events only in a 6x6 patch at rows 20-25, columns 10-15: keypoints only in its 3x3 dilation.
  for (int64_t y = 20; y < 26; ++y)
    for (int64_t x = 10; x < 16; ++x) in[(16 * 40 + y) * 48 + x] = 1;
  const Features e = extract_events(eb, in, o);
  EXPECT_GT(e.kp.keypoints.shape()[0], 0);
  for (int64_t i = 0; i < e.kp.keypoints.shape()[0]; ++i) {
    EXPECT_GE(e.kp.keypoints[2 * i], 9);
    EXPECT_LE(e.kp.keypoints[2 * i], 16);
    EXPECT_GE(e.kp.keypoints[2 * i + 1], 19);
    EXPECT_LE(e.kp.keypoints[2 * i + 1], 26);
  }
  EXPECT_THROW(extract_events(eb, Tensor({16, 40, 48}), o), Error);
}
