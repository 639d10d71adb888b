// The teacher pipeline's geometry: homographic adaptation unwarps into the right frame, the
// descriptor loss's cell correspondences, homography evaluation on exact and on broken features.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "train/homographic_adaptation.h"
#include "train/homography_eval.h"
#include "train/superpoint_stage.h"

using namespace evn;
using namespace evn::train;

namespace {

cv::Mat smooth_image(int H, int W, uint64_t seed) {
  cv::Mat small(H / 8, W / 8, CV_32F), big, out;
  Rng rng(seed);
  for (int i = 0; i < small.rows * small.cols; ++i) small.at<float>(i) = static_cast<float>(rng.uniform(20, 235));
  cv::resize(small, big, cv::Size(W, H), 0, 0, cv::INTER_CUBIC);
  big.convertTo(out, CV_8U);
  return out;
}

}  // namespace

TEST(HomographicAdaptation, AveragesInTheOriginalFrame) {
  // With the image itself as the "detector", every warped-and-unwarped copy lands back on the
  // original: the average equals the image up to interpolation, wherever some copy saw it. A wrong
  // warp direction or a missing unwarp moves content by pixels and fails this.
  const cv::Mat img = smooth_image(96, 128, 5);
  const HeatmapFn identity = [](const cv::Mat& g) {
    cv::Mat f;
    g.convertTo(f, CV_32F);
    return f;
  };
  AdaptationOptions o;
  o.homographies = 12;
  o.border_margin = 2;
  Rng rng(3);
  const cv::Mat heat = adapted_heatmap(identity, img, o, rng);
  double err = 0;
  int n = 0;
  for (int y = 10; y < img.rows - 10; ++y)
    for (int x = 10; x < img.cols - 10; ++x) {
      err += std::abs(heat.at<float>(y, x) - img.at<uint8_t>(y, x));
      ++n;
    }
  EXPECT_LT(err / n, 1.5) << "mean absolute difference in grey levels";
  // One homography (the identity) is the plain detector output.
  o.homographies = 1;
  EXPECT_EQ(cv::norm(adapted_heatmap(identity, img, o, rng), identity(img), cv::NORM_INF), 0.0);
  // Keypoints of a heat map with two peaks: both found, by decreasing score.
  cv::Mat h = cv::Mat::zeros(64, 64, CV_32F);
  h.at<float>(20, 30) = 0.5f;
  h.at<float>(40, 12) = 0.9f;
  const auto kp = heatmap_keypoints(h, AdaptationOptions());
  ASSERT_EQ(kp.size(), 2u);
  EXPECT_EQ(kp[0].x(), 12);
  EXPECT_EQ(kp[0].y(), 40);
  EXPECT_EQ(kp[1].x(), 30);
}

TEST(HomographicAdaptation, CropsFitAndRepeat) {
  const cv::Mat img = smooth_image(480, 640, 1);
  CropOptions o;
  Rng a(9), b(9);
  const auto c1 = photo_crops(img, o, a), c2 = photo_crops(img, o, b);
  ASSERT_EQ(c1.size(), 12u);  // 3 scales x 4 (0.5 x 640x480 = 320x240 still fits)
  for (size_t i = 0; i < c1.size(); ++i) {
    EXPECT_EQ(c1[i].image.size(), cv::Size(320, 240));
    EXPECT_EQ(cv::norm(c1[i].image, c2[i].image, cv::NORM_INF), 0.0);
  }
}

TEST(SuperPointLoss, CellCorrespondenceFollowsTheHomography) {
  const int Hc = 4, Wc = 5, P = Hc * Wc;
  const auto s = cell_correspondence(Eigen::Matrix3d::Identity(), Hc, Wc, 7.5);
  for (int p = 0; p < P; ++p)
    for (int q = 0; q < P; ++q) EXPECT_EQ(s[static_cast<size_t>(p) * P + q], p == q ? 1.f : 0.f);
  Eigen::Matrix3d T = Eigen::Matrix3d::Identity();
  T(0, 2) = 8;  // one cell to the right
  const auto t = cell_correspondence(T, Hc, Wc, 7.5);
  for (int p = 0; p < P; ++p)
    for (int q = 0; q < P; ++q) {
      const bool expect = (p % Wc) + 1 < Wc && q == p + 1;
      EXPECT_EQ(t[static_cast<size_t>(p) * P + q], expect ? 1.f : 0.f) << p << " " << q;
    }
}

TEST(HomographyEval, ExactFeaturesScorePerfectlyAndShuffledOnesFail) {
  HomographyPair p;
  p.a = smooth_image(240, 320, 2);
  p.b = p.a.clone();
  PairSetOptions po;
  Rng rng(4);
  p.H = geometry::sample_homography(320, 240, po.sampler, rng);
  LocalFeatures fa, fb;
  Rng r2(5);
  std::vector<Eigen::Vector2d> pts;
  while (pts.size() < 200) {
    const Eigen::Vector2d x(r2.uniform(0, 319), r2.uniform(0, 239));
    Eigen::Vector2d y;
    if (geometry::warp_point(p.H, x, &y) && geometry::in_field_of_view(y, 320, 240) && y.x() >= 0 && y.y() >= 0 &&
        y.x() <= 319 && y.y() <= 239)
      pts.push_back(x);
  }
  fa.keypoints = pts;
  fb.keypoints = geometry::warp_points(p.H, pts);
  fa.descriptors = cv::Mat(200, 32, CV_32F);
  cv::RNG cr(11);
  cr.fill(fa.descriptors, cv::RNG::NORMAL, 0, 1);
  fb.descriptors = fa.descriptors.clone();
  const PairResult r = evaluate_pair(p, fa, fb, MatchOptions());
  EXPECT_LT(r.corner_error, 1e-3);
  EXPECT_NEAR(r.repeatability, 1.0, 1e-12);
  EXPECT_NEAR(r.localization_error, 0.0, 1e-9);
  EXPECT_NEAR(r.matching_score, 1.0, 1e-12);
  EXPECT_EQ(r.matches, 200);
  // Descriptors that do not correspond: no homography within 5 px, matching score near 0.
  cv::Mat other(200, 32, CV_32F);
  cr.fill(other, cv::RNG::NORMAL, 0, 1);
  fb.descriptors = other;
  const PairResult bad = evaluate_pair(p, fa, fb, MatchOptions());
  EXPECT_GT(bad.corner_error, 5.0);
  EXPECT_LT(bad.matching_score, 0.1);
  const HomographyFigures f = summarize({r, bad});
  EXPECT_NEAR(f.accuracy_3px, 0.5, 1e-12);
  EXPECT_NEAR(f.repeatability, 1.0, 1e-12);
}
