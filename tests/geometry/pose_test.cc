// Relative pose on known geometry, the Ceres refinement, the RANSAC loop with a mock estimator,
// and the AUC conventions against hand-computed values.
#include <gtest/gtest.h>

#include <cstdio>

#include "core/error.h"
#include "geometry/metrics.h"
#include "geometry/pose.h"
#include "geometry/synthetic_scene.h"

namespace evn::geometry {
namespace {

TEST(RelativePose, ExactCorrespondencesAllCameraModels) {
  Rng rng(11);
  Camera ev = pinhole(640, 360, 320);
  ev.model = CameraModel::kKB4;
  ev.dist = {0.0035, 0.0045, -0.0027, 0.0003};
  Camera fr = pinhole(512, 512, 380);
  fr.model = CameraModel::kRadTan;
  fr.dist = {-0.2, 0.05, 0.001, 0.0005};
  const std::vector<std::pair<Camera, Camera>> rigs = {{pinhole(346, 260, 226), pinhole(346, 260, 226)}, {ev, fr}};
  for (const auto& [c0, c1] : rigs) {
    for (int rep = 0; rep < 5; ++rep) {
      const auto s = make_scene(rng, 200, 0, 0, c0, c1);
      RelativePoseOptions o;
      o.refine = true;
      const RelativePose p = estimate_relative_pose(s.x0, s.x1, c0, c1, o);
      ASSERT_TRUE(p.success);
      EXPECT_LT(pose_error_deg(p.R, p.t, s.R, s.t), 1e-6) << camera_model_name(c0.model) << " rep " << rep;
      EXPECT_EQ(p.num_inliers, 200);
    }
  }
}

TEST(RelativePose, NoiseAndOutliersDegradeGracefully) {
  Rng rng(12);
  const Camera c = pinhole(640, 480, 500);
  std::printf("\n  noise_px outliers | median pose error (deg) protocol  refined | inlier ratio\n");
  double prev = 0;
  for (double noise : {0.0, 0.5, 1.0, 2.0})
    for (double out : {0.0, 0.3, 0.5}) {
      std::vector<double> e0, e1, ir;
      for (int rep = 0; rep < 5; ++rep) {
        const auto s = make_scene(rng, 300, noise, out, c, c);
        RelativePoseOptions o;
        RelativePose p = estimate_relative_pose(s.x0, s.x1, c, c, o);
        o.refine = true;
        RelativePose q = estimate_relative_pose(s.x0, s.x1, c, c, o);
        e0.push_back(p.success ? pose_error_deg(p.R, p.t, s.R, s.t) : INFINITY);
        e1.push_back(q.success ? pose_error_deg(q.R, q.t, s.R, s.t) : INFINITY);
        ir.push_back(inlier_ratio(p.inlier_mask));
      }
      std::sort(e0.begin(), e0.end());
      std::sort(e1.begin(), e1.end());
      std::sort(ir.begin(), ir.end());
      std::printf("  %8.1f %8.1f | %30.4f %8.4f | %.3f\n", noise, out, e0[2], e1[2], ir[2]);
      EXPECT_LT(e0[2], 0.01 + 2.0 * noise * (1 + out)) << "noise " << noise << " outliers " << out;
      EXPECT_LT(e1[2], 0.01 + 2.0 * noise * (1 + out)) << "noise " << noise << " outliers " << out;
      // Outliers are rejected; noisy inliers fall off with the 1 px threshold (the protocol's).
      EXPECT_LE(ir[2], 1 - out + 0.03);
      if (noise == 0.0) EXPECT_NEAR(ir[2], 1 - out, 0.03);
      if (out == 0.0) {
        EXPECT_GE(e0[2] + 1e-9, prev * 0.3);  // error grows with noise (loosely: medians of 5)
        prev = e0[2];
      }
    }
}

TEST(RelativePose, RefinementLowersItsCostAndNeverRaisesCleanError) {
  Rng rng(13);
  const Camera c = pinhole(640, 480, 500);
  for (int rep = 0; rep < 10; ++rep) {
    const auto s = make_scene(rng, 300, 0.5, 0, c, c);
    RelativePoseOptions o;
    o.refine = true;
    const RelativePose p = estimate_relative_pose(s.x0, s.x1, c, c, o);
    ASSERT_TRUE(p.success);
    EXPECT_LE(p.refine_cost_after, p.refine_cost_before);
    o.refine = false;
    const RelativePose q = estimate_relative_pose(s.x0, s.x1, c, c, o);
    EXPECT_LE(pose_error_deg(p.R, p.t, s.R, s.t), pose_error_deg(q.R, q.t, s.R, s.t) + 0.05) << rep;
  }
  // On exact data a perturbed start converges back.
  const auto s = make_scene(rng, 100, 0, 0, c, c);
  Points2 a, b;
  for (size_t i = 0; i < s.x0.size(); ++i) {
    Eigen::Vector2d p, q;
    c.undistort(s.x0[i], &p);
    c.undistort(s.x1[i], &q);
    a.push_back(p);
    b.push_back(q);
  }
  Eigen::Matrix3d R = Eigen::AngleAxisd(0.01, Eigen::Vector3d::UnitY()).toRotationMatrix() * s.R;
  Eigen::Vector3d t = (s.t + Eigen::Vector3d(0.02, -0.01, 0.0)).normalized();
  double before;
  const double after = refine_relative_pose(a, b, 500, &R, &t, 100, &before);
  EXPECT_LT(after, 1e-6 * before);
  EXPECT_LT(pose_error_deg(R, t, s.R, s.t), 1e-5);
}

TEST(RelativePose, BadInputReportsFailureOrThrows) {
  const Camera c = pinhole(640, 480, 500);
  EXPECT_FALSE(estimate_relative_pose(Points2(4, Eigen::Vector2d(1, 1)), Points2(4, Eigen::Vector2d(2, 2)), c, c).success);
  const RelativePose same = estimate_relative_pose(Points2(50, Eigen::Vector2d(1, 1)), Points2(50, Eigen::Vector2d(2, 2)), c, c);
  SUCCEED() << "identical points: success=" << same.success;  // must simply not crash
  Points2 a(10, Eigen::Vector2d(1, 1));
  a[2].y() = std::numeric_limits<double>::infinity();
  EXPECT_THROW(estimate_relative_pose(a, Points2(10, Eigen::Vector2d(1, 1)), c, c), Error);
  EXPECT_THROW(estimate_relative_pose(a, Points2(3), c, c), Error);
  Camera bad = c;
  bad.width = 0;
  EXPECT_THROW(estimate_relative_pose(Points2(10), Points2(10), bad, c), Error);
}

// A mock estimator: "models" are data indices; residual 0 for inliers, large for outliers.
struct MockEstimator {
  using Model = int;
  int n, inliers;
  mutable int generated = 0;
  int sample_size() const { return 2; }
  int num_data() const { return n; }
  int generate(const std::vector<int>& s, std::vector<Model>* m) const {
    ++generated;
    m->push_back(s[0] < inliers && s[1] < inliers ? 1 : 0);  // good model only from clean samples
    return 1;
  }
  double residual(const Model& m, int i) const { return m == 1 ? (i < inliers ? 0.0 : 10.0) : (i == 0 ? 0.0 : 10.0); }
  bool refine(const std::vector<int>&, Model*) const { return false; }
};

TEST(Ransac, StopsAtTheIterationCountOfTheFormula) {
  MockEstimator est{1000, 400};
  RansacOptions o;
  o.confidence = 0.99;
  Rng rng(3);
  int model;
  const RansacStats st = ransac(est, o, rng, &model);
  ASSERT_TRUE(st.success);
  EXPECT_EQ(st.num_inliers, 400);
  EXPECT_DOUBLE_EQ(st.inlier_ratio, 0.4);
  const int needed = ransac_iterations_needed(0.4, 2, 0.99, o.max_iterations);
  EXPECT_EQ(needed, static_cast<int>(std::ceil(std::log(0.01) / std::log(1 - 0.16))));  // 27
  // Once a clean sample is found the loop runs until the formula's count, not max_iterations.
  EXPECT_GE(st.iterations, needed);
  EXPECT_LE(st.iterations, needed + 200);
  EXPECT_EQ(ransac_iterations_needed(1.0, 7, 0.999, 100), 1);
  EXPECT_EQ(ransac_iterations_needed(0.0, 7, 0.999, 100), 100);
  MockEstimator few{1, 1};
  EXPECT_FALSE(ransac(few, o, rng, &model).success);
  o.confidence = 1.5;
  EXPECT_THROW(ransac(est, o, rng, &model), Error);
}

TEST(Metrics, AngleErrors) {
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.1, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  EXPECT_NEAR(rotation_error_deg(R, Eigen::Matrix3d::Identity()), 0.1 * 180 / M_PI, 1e-9);
  EXPECT_NEAR(translation_error_deg(Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(-1, 0.01, 0)), std::atan(0.01) * 180 / M_PI, 1e-9);
  EXPECT_NEAR(translation_error_deg(Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, 1, 0)), 90, 1e-9);
  EXPECT_TRUE(std::isnan(translation_error_deg(Eigen::Vector3d::Zero(), Eigen::Vector3d(1, 0, 0))));
  EXPECT_NEAR(pose_error_deg(R, Eigen::Vector3d::Zero(), Eigen::Matrix3d::Identity(), Eigen::Vector3d(1, 0, 0)),
              0.1 * 180 / M_PI, 1e-9);  // t error not finite: R error alone
}

TEST(Metrics, AucBothConventionsByHand) {
  const std::vector<double> e = {1.0, 3.0, 12.0, INFINITY};
  // EI-Nexus (drop inf): n = 3, points (0,0) (1,1/3) (3,2/3) (12,1).
  // @5: [0,1]: 1/6; [1,3]: 1; [3,5]: 4/3 -> 2.5/5 = 0.5
  // @10: + [5,10] 10/3 -> (2.5 + 10/3)/10; @20: + [10,12] (4/3... recomputed below
  const double a5 = (1.0 / 6 + 1.0 + 4.0 / 3) / 5;
  const double a10 = (1.0 / 6 + 1.0 + 2.0 / 3 * 7) / 10;
  const double a20 = (1.0 / 6 + 1.0 + (2.0 / 3 + 1.0) / 2 * 9 + 8.0) / 20;
  auto d = pose_auc(e, {5, 10, 20}, true);
  EXPECT_NEAR(d[0], a5, 1e-12);
  EXPECT_NEAR(d[1], a10, 1e-12);
  EXPECT_NEAR(d[2], a20, 1e-12);
  // SuperGlue (inf kept): n = 4, recalls 1/4, 2/4, 3/4.
  const double s5 = (1.0 / 8 + (0.25 + 0.5) / 2 * 2 + 0.5 * 2) / 5;
  const double s20 = (1.0 / 8 + 0.75 + (0.5 + 0.75) / 2 * 9 + 0.75 * 8) / 20;
  auto g = pose_auc(e, {5, 20}, false);
  EXPECT_NEAR(g[0], s5, 1e-12);
  EXPECT_NEAR(g[1], s20, 1e-12);
  EXPECT_EQ(pose_auc({INFINITY, NAN}, {5}, true)[0], 0.0);
  EXPECT_EQ(pose_auc({}, {5}, false)[0], 0.0);
  EXPECT_NEAR(pose_auc({0, 0}, {5}, false)[0], 1.0, 1e-12);
  EXPECT_THROW(pose_auc({1}, {0}, true), Error);
}

TEST(Metrics, EpipolarPrecisionAndInlierRatio) {
  Rng rng(14);
  const Camera c = pinhole(640, 480, 500);
  const auto s = make_scene(rng, 100, 0, 0.3, c, c);
  const Eigen::Matrix3d F = fundamental_from_pose(s.R, s.t, c.K(), c.K());
  const double p = epipolar_precision(F, s.x0, s.x1, 1.0);
  EXPECT_GE(p, 0.7);        // all 70 inliers, plus outliers that land on their line by chance
  EXPECT_LE(p, 0.75);
  EXPECT_DOUBLE_EQ(inlier_ratio({1, 0, 1, 1}), 0.75);
  EXPECT_THROW(epipolar_precision(F, s.x0, Points2(2), 1.0), Error);
}

}  // namespace
}  // namespace evn::geometry
