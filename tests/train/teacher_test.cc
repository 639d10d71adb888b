// The teacher pipeline's geometry: homographic adaptation unwarps into the right frame, the
// descriptor loss's cell correspondences, homography evaluation on exact and on broken features.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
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

struct ScopedCache {  // the photo cache in a temporary folder for one test
  std::string old;
  bool had;
  explicit ScopedCache(const std::string& d) {
    const char* o = std::getenv("EVN_CACHE_DIR");
    had = o != nullptr;
    if (had) old = o;
    setenv("EVN_CACHE_DIR", d.c_str(), 1);
  }
  ~ScopedCache() { had ? setenv("EVN_CACHE_DIR", old.c_str(), 1) : unsetenv("EVN_CACHE_DIR"); }
};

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

TEST(HomographicAdaptation, LabelSetRoundTripResumeAndRefusal) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("evn_labels_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir / "photos");
  ScopedCache cache((dir / "cache").string());
  for (int i = 0; i < 2; ++i) cv::imwrite((dir / "photos" / ("p" + std::to_string(i) + ".png")).string(), smooth_image(64, 96, 10 + i));
  const auto photos = resolve_photos({(dir / "photos/p0.png").string(), (dir / "photos/p1.png").string()});
  Rng rng(1);
  nn::SuperPoint net(rng);
  LabelSetOptions o;
  o.adaptation.homographies = 2;
  o.adaptation.threshold = 0.f;  // a random detector: keep every NMS peak so the files hold points
  o.crops.height = 32;
  o.crops.width = 48;
  o.crops.scales = {1.0};
  o.crops.crops_per_scale = 2;
  o.progress = false;
  const std::string out = (dir / "labels").string();
  EXPECT_EQ(build_label_set(net, Precision::kFp32, photos, o, out, "abc"), 4);
  const auto a = read_label_set(out);
  ASSERT_EQ(a.size(), 4u);
  EXPECT_EQ(a[0].source, "p0.png");
  EXPECT_EQ(a[3].source, "p1.png");
  EXPECT_FALSE(a[0].keypoints.empty());
  for (const auto& e : a) {
    const cv::Mat g = cv::imread(e.image_file, cv::IMREAD_GRAYSCALE);
    EXPECT_EQ(g.size(), cv::Size(48, 32));
    for (const auto& k : e.keypoints) EXPECT_TRUE(k.x() >= 0 && k.x() < 48 && k.y() >= 0 && k.y() < 32);
  }
  // A rerun keeps the finished entries (a removed one is redone, identically).
  fs::remove(dir / "labels/00002.png");
  EXPECT_EQ(build_label_set(net, Precision::kFp32, photos, o, out, "abc"), 4);
  const auto b = read_label_set(out);
  for (size_t i = 0; i < a.size(); ++i) EXPECT_EQ(a[i].keypoints, b[i].keypoints) << i;
  // Other options or other weights on the same directory are refused.
  o.adaptation.homographies = 3;
  EXPECT_THROW(build_label_set(net, Precision::kFp32, photos, o, out, "abc"), Error);
  o.adaptation.homographies = 2;
  EXPECT_THROW(build_label_set(net, Precision::kFp32, photos, o, out, "other"), Error);
  fs::remove_all(dir);
}
