// Cameras, homographies, MNN matching, F-RANSAC, relative pose, metrics: known geometry.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cstdio>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>

#include "core/error.h"
#include "geometry/homography.h"
#include "geometry/matching.h"
#include "geometry/metrics.h"
#include "geometry/pose.h"
#include "geometry/synthetic_scene.h"

namespace evn::geometry {
namespace {

std::vector<Camera> all_models() {
  Camera p = pinhole(640, 480, 400);
  Camera rt = p;
  rt.model = CameraModel::kRadTan;
  rt.dist = {-0.28, 0.07, 0.001, -0.0005};
  Camera kb = pinhole(1280, 720, 550);
  kb.model = CameraModel::kKB4;
  kb.dist = {0.0035, 0.0045, -0.0027, 0.0003};  // TUM-VIE-like
  return {p, rt, kb};
}

TEST(Camera, ProjectUnprojectRoundTripAllModels) {
  Rng rng(1);
  for (const Camera& c : all_models()) {
    c.check();
    for (int i = 0; i < 500; ++i) {
      const Eigen::Vector2d px(rng.uniform(0, c.width - 1), rng.uniform(0, c.height - 1));
      Eigen::Vector3d b;
      ASSERT_TRUE(c.unproject(px, &b)) << camera_model_name(c.model) << " " << px.transpose();
      EXPECT_NEAR(b.norm(), 1, 1e-12);
      Eigen::Vector2d q;
      ASSERT_TRUE(c.project(b * 3.7, &q));
      EXPECT_LT((q - px).norm(), 1e-7) << camera_model_name(c.model);
      Eigen::Vector2d xn;
      ASSERT_TRUE(c.undistort(px, &xn));
      ASSERT_TRUE(c.project(xn.homogeneous(), &q));
      EXPECT_LT((q - px).norm(), 1e-7);
    }
  }
}

TEST(Camera, KnownProjectionsAndBadInput) {
  Camera c = pinhole(100, 80, 50);
  Eigen::Vector2d px;
  ASSERT_TRUE(c.project(Eigen::Vector3d(1, -2, 4), &px));
  EXPECT_DOUBLE_EQ(px.x(), 50 * 0.25 + 49.5);
  EXPECT_DOUBLE_EQ(px.y(), 50 * -0.5 + 39.5);
  EXPECT_FALSE(c.project(Eigen::Vector3d(0, 0, -1), &px));
  EXPECT_FALSE(c.project(Eigen::Vector3d(std::nan(""), 0, 1), &px));
  Camera kb = all_models()[2];
  EXPECT_TRUE(kb.project(Eigen::Vector3d(1, 0, -0.1), &px));  // KB4 images rays past 90 degrees
  Eigen::Vector3d b;
  EXPECT_FALSE(c.unproject(Eigen::Vector2d(std::nan(""), 0), &b));
  Camera bad = c;
  bad.fx = 0;
  EXPECT_THROW(bad.check(), Error);
}

TEST(Camera, ScalingAndCroppingKeepProjectionsConsistent) {
  const Camera c = all_models()[1];
  const Camera s = c.scaled(0.5, 0.5), k = c.cropped(40, 30, 320, 240);
  EXPECT_EQ(s.width, 320);
  Eigen::Vector2d a, b, d;
  const Eigen::Vector3d X(0.3, -0.2, 2.0);
  ASSERT_TRUE(c.project(X, &a));
  ASSERT_TRUE(s.project(X, &b));
  ASSERT_TRUE(k.project(X, &d));
  EXPECT_NEAR(b.x(), (a.x() + 0.5) * 0.5 - 0.5, 1e-9);  // pixel-centre convention
  EXPECT_NEAR(d.y(), a.y() - 30, 1e-9);
  EXPECT_THROW(c.cropped(600, 0, 100, 10), Error);
}

TEST(Homography, SamplerIsSeededAndKeepsThePatchInView) {
  HomographySamplerOptions o;
  for (uint64_t seed = 0; seed < 200; ++seed) {
    Rng a(seed), b(seed);
    const Eigen::Matrix3d H = sample_homography(346, 260, o, a);
    EXPECT_EQ((H - sample_homography(346, 260, o, b)).norm(), 0.0);
    // The centred 80% patch maps inside the image (no artifacts).
    const double m = 0.1;
    for (auto [u, v] : std::vector<std::pair<double, double>>{{m, m}, {m, 1 - m}, {1 - m, m}, {1 - m, 1 - m}}) {
      Eigen::Vector2d y;
      ASSERT_TRUE(warp_point(H, Eigen::Vector2d(u * 346 - 0.5, v * 260 - 0.5), &y));
      EXPECT_TRUE(y.x() >= -0.5 - 1e-9 && y.y() >= -0.5 - 1e-9 && y.x() <= 345.5 + 1e-9 && y.y() <= 259.5 + 1e-9)
          << "seed " << seed << " corner -> " << y.transpose();
    }
  }
  // The rotation range is used: some samples rotate by more than 0.5 rad.
  int big = 0;
  for (uint64_t seed = 0; seed < 200; ++seed) {
    Rng r(seed);
    HomographySamplerOptions q;  // a small patch so that large rotations fit in the image
    q.patch_ratio = 0.5;
    q.perspective = q.scaling = q.translation = false;
    const Eigen::Matrix3d H = sample_homography(400, 400, q, r);
    big += std::abs(std::atan2(H(1, 0), H(0, 0))) > 0.5;
  }
  EXPECT_GT(big, 10);
  HomographySamplerOptions bad;
  bad.patch_ratio = 0;
  Rng r(0);
  EXPECT_THROW(sample_homography(10, 10, bad, r), Error);
}

TEST(Homography, DltComposeInvertWarp) {
  Rng rng(3);
  Eigen::Matrix3d H;
  H << 1.1, 0.05, 3, -0.02, 0.95, -7, 1e-4, -2e-4, 1;
  Points2 a, b;
  for (int i = 0; i < 20; ++i) {
    a.emplace_back(rng.uniform(0, 300), rng.uniform(0, 200));
    Eigen::Vector2d y;
    warp_point(H, a.back(), &y);
    b.push_back(y);
  }
  const Eigen::Matrix3d Hf = homography_from_points(a, b);
  EXPECT_LT((Hf - H).norm(), 1e-8);
  const Eigen::Matrix3d I = compose(invert_homography(H), H);
  EXPECT_LT((I / I(2, 2) - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  const auto back = warp_points(invert_homography(H), b);
  for (size_t i = 0; i < a.size(); ++i) EXPECT_LT((back[i] - a[i]).norm(), 1e-9);
  EXPECT_THROW(homography_from_points({a[0], a[1], a[2]}, {b[0], b[1], b[2]}), Error);
  EXPECT_THROW(homography_from_points({a[0], a[0], a[0], a[0]}, {b[0], b[1], b[2], b[3]}), Error);
  EXPECT_THROW(invert_homography(Eigen::Matrix3d::Zero()), Error);
  EXPECT_FALSE(in_field_of_view(Eigen::Vector2d(-0.6, 3), 10, 10));
  EXPECT_TRUE(in_field_of_view(Eigen::Vector2d(9.49, 9.49), 10, 10));
}

Tensor random_unit(int64_t n, int64_t d, Rng& rng) {
  Tensor t({n, d});
  for (int64_t i = 0; i < n; ++i) {
    double s = 0;
    for (int64_t k = 0; k < d; ++k) {
      t[i * d + k] = static_cast<float>(rng.normal());
      s += t[i * d + k] * t[i * d + k];
    }
    for (int64_t k = 0; k < d; ++k) t[i * d + k] /= static_cast<float>(std::sqrt(s));
  }
  return t;
}

TEST(Matching, MutualNearestNeighboursAgainstBruteForce) {
  Rng rng(4);
  Tensor d0 = random_unit(300, 256, rng), d1 = random_unit(250, 256, rng);
  for (int i = 0; i < 200; ++i)  // plant true matches: noisy copies
    for (int k = 0; k < 256; ++k) d1[i * 256 + k] = d0[(i + 50) * 256 + k] + 0.02f * static_cast<float>(rng.normal());
  const Matches m = match_mnn(d0, d1);
  // Brute force in double.
  auto sim = [&](int i, int j) {
    double s = 0;
    for (int k = 0; k < 256; ++k) s += static_cast<double>(d0[i * 256 + k]) * d1[j * 256 + k];
    return s;
  };
  std::vector<int> nn0(300), nn1(250);
  for (int i = 0; i < 300; ++i) {
    int b = 0;
    for (int j = 1; j < 250; ++j) if (sim(i, j) > sim(i, b)) b = j;
    nn0[i] = b;
  }
  for (int j = 0; j < 250; ++j) {
    int b = 0;
    for (int i = 1; i < 300; ++i) if (sim(i, j) > sim(b, j)) b = i;
    nn1[j] = b;
  }
  std::vector<std::pair<int, int>> want;
  for (int i = 0; i < 300; ++i) if (nn1[nn0[i]] == i) want.emplace_back(i, nn0[i]);
  ASSERT_EQ(m.size(), want.size());
  for (size_t k = 0; k < want.size(); ++k) {
    EXPECT_EQ(m.idx0[k], want[k].first);
    EXPECT_EQ(m.idx1[k], want[k].second);
    EXPECT_NEAR(m.similarity[k], sim(want[k].first, want[k].second), 1e-5);
  }
  int planted = 0;
  for (size_t k = 0; k < m.size(); ++k) planted += m.idx0[k] == m.idx1[k] + 50;
  EXPECT_GE(planted, 195);
  MatchOptions strict;
  strict.min_similarity = 0.9;
  for (float s : match_mnn(d0, d1, strict).similarity) EXPECT_GE(s, 0.9f);
  MatchOptions half;
  half.bf16 = true;
  const Matches mb = match_mnn(d0, d1, half);
  int agree = 0;
  for (size_t k = 0; k < mb.size(); ++k) agree += mb.idx0[k] == mb.idx1[k] + 50;
  EXPECT_GE(agree, 195);  // the planted matches survive bf16 rounding
  EXPECT_NEAR(static_cast<double>(mb.size()), static_cast<double>(m.size()), 0.03 * m.size());
  MatchOptions ratio;
  ratio.ratio = 0.8;
  EXPECT_LE(match_mnn(d0, d1, ratio).size(), m.size());
  EXPECT_THROW(match_mnn(d0, random_unit(3, 128, rng)), Error);
  EXPECT_EQ(match_mnn(Tensor({0, 256}), d1).size(), 0u);
}

TEST(Fundamental, ExactDataAndAgreementWithOpenCV) {
  Rng rng(5);
  Camera c0 = pinhole(640, 480, 450), c1 = pinhole(512, 512, 380);
  const auto s = make_scene(rng, 100, 0, 0, c0, c1);
  const Eigen::Matrix3d Fgt = fundamental_from_pose(s.R, s.t, c0.K(), c1.K());
  Eigen::Matrix3d F8;
  ASSERT_EQ(fundamental_8point(s.x0, s.x1, &F8), 1);
  for (size_t i = 0; i < s.x0.size(); ++i) EXPECT_LT(sampson_distance(F8, s.x0[i], s.x1[i]), 1e-6);
  const Eigen::Matrix3d Fg = Fgt / Fgt.norm();
  EXPECT_LT(std::min((F8 - Fg).norm(), (F8 + Fg).norm()), 1e-6);
  std::vector<Eigen::Matrix3d> F7;
  const Points2 a(s.x0.begin(), s.x0.begin() + 7), b(s.x1.begin(), s.x1.begin() + 7);
  const int n7 = fundamental_7point(a, b, &F7);
  ASSERT_GE(n7, 1);
  double best = 1e9;
  for (const auto& F : F7) best = std::min(best, std::min((F - Fg).norm(), (F + Fg).norm()));
  EXPECT_LT(best, 1e-6);
  // OpenCV's 8-point on the same noisy data agrees with ours.
  const auto noisy = make_scene(rng, 200, 0.5, 0, c0, c1);
  std::vector<cv::Point2d> p0, p1;
  for (size_t i = 0; i < noisy.x0.size(); ++i) {
    p0.emplace_back(noisy.x0[i].x(), noisy.x0[i].y());
    p1.emplace_back(noisy.x1[i].x(), noisy.x1[i].y());
  }
  cv::Mat Fcv = cv::findFundamentalMat(p0, p1, cv::FM_8POINT);
  Eigen::Matrix3d Fo;
  cv::cv2eigen(Fcv, Fo);
  Fo /= Fo.norm();
  Eigen::Matrix3d Fn;
  fundamental_8point(noisy.x0, noisy.x1, &Fn);
  double eo = 0, en = 0;
  for (size_t i = 0; i < noisy.x0.size(); ++i) {
    eo += sampson_distance(Fo, noisy.x0[i], noisy.x1[i]);
    en += sampson_distance(Fn, noisy.x0[i], noisy.x1[i]);
  }
  EXPECT_NEAR(en / eo, 1.0, 0.02) << "ours " << en << " opencv " << eo;
}

TEST(Fundamental, RansacWithOutliersAndBadInput) {
  Rng rng(6);
  Camera c = pinhole(640, 480, 500);
  const auto s = make_scene(rng, 400, 0.3, 0.5, c, c);
  FundamentalOptions o;
  for (bool seven : {true, false}) {
    o.use_7point = seven;
    const FundamentalResult r = estimate_fundamental(s.x0, s.x1, o);
    ASSERT_TRUE(r.success);
    int tp = 0, fp = 0;
    for (size_t i = 0; i < s.x0.size(); ++i) (i < s.num_inliers ? tp : fp) += r.stats.inlier_mask[i];
    EXPECT_GT(tp, 0.85 * s.num_inliers) << "7pt=" << seven;
    EXPECT_LT(fp, 0.05 * s.num_inliers) << "7pt=" << seven;
    const FundamentalResult again = estimate_fundamental(s.x0, s.x1, o);
    EXPECT_EQ((again.F - r.F).norm(), 0.0);  // seeded: repeatable
  }
  // Bad input: a reported failure or a clear error, never a crash.
  EXPECT_FALSE(estimate_fundamental(Points2(5, Eigen::Vector2d(1, 2)), Points2(5, Eigen::Vector2d(3, 4))).success);
  EXPECT_FALSE(estimate_fundamental(Points2(30, Eigen::Vector2d(1, 2)), Points2(30, Eigen::Vector2d(3, 4))).success);
  Points2 line0, line1;
  for (int i = 0; i < 30; ++i) {
    line0.emplace_back(i, 2 * i);
    line1.emplace_back(3 * i, i);
  }
  const auto collinear = estimate_fundamental(line0, line1);
  SUCCEED() << "collinear: success=" << collinear.success;
  Points2 nan0 = s.x0;
  nan0[3].x() = std::nan("");
  EXPECT_THROW(estimate_fundamental(nan0, s.x1), Error);
  EXPECT_THROW(estimate_fundamental(s.x0, Points2(3)), Error);
  EXPECT_THROW(fundamental_7point(s.x0, s.x1, nullptr), Error);
}

TEST(Fundamental, ConfidenceIsExpOfMinusSampsonInPixels) {
  Rng rng(7);
  Camera c = pinhole(640, 480, 500);
  const auto s = make_scene(rng, 20, 0, 0, c, c);
  const Eigen::Matrix3d F = fundamental_from_pose(s.R, s.t, c.K(), c.K());
  EXPECT_NEAR(epipolar_confidence(F, s.x0[0], s.x1[0]), 1.0, 1e-9);
  // Move x1 by 2 px along the epipolar line's normal: Sampson ~ 2 / sqrt(1 + |l0|^2/|l1|^2).
  const Eigen::Vector3d l1 = F * s.x0[1].homogeneous(), l0 = F.transpose() * s.x1[1].homogeneous();
  const Eigen::Vector2d n = l1.head<2>().normalized();
  const Eigen::Vector2d moved = s.x1[1] + 2 * n;
  const Eigen::Vector3d l0m = F.transpose() * moved.homogeneous();
  const double want = 2 * l1.head<2>().norm() / std::sqrt(l1.head<2>().squaredNorm() + l0m.head<2>().squaredNorm());
  EXPECT_NEAR(sampson_distance(F, s.x0[1], moved), want, 1e-9);
  EXPECT_NEAR(epipolar_confidence(F, s.x0[1], moved), std::exp(-want), 1e-9);
  EXPECT_NEAR(symmetric_epipolar_distance(F, s.x0[1], moved),
              std::sqrt(0.5 * (4 + std::pow(2 * l1.head<2>().norm() / l0m.head<2>().norm(), 2))), 1e-9);
  (void)l0;
}

}  // namespace
}  // namespace evn::geometry
