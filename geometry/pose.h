#pragma once
// Relative pose between two cameras: X1 = R X0 + t (camera-0 frame to camera-1 frame), |t| = 1.
// Essential matrix E = [t]x R, so x1n^T E x0n = 0 for undistorted normalised points.
#include <Eigen/Core>
#include <vector>

#include "geometry/camera.h"
#include "geometry/fundamental.h"

namespace evn::geometry {

struct RelativePoseOptions {
  double ransac_threshold_px = 1.0;  // divided by the mean focal length (B 4.1)
  double confidence = 0.999;
  bool refine = false;               // Ceres refinement of (R, t) on the inliers (Sampson error)
  int refine_iterations = 50;
  void check() const;
};

struct RelativePose {
  bool success = false;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  std::vector<uint8_t> inlier_mask;  // cheirality inliers of the chosen E block
  int num_inliers = 0;
  double refine_cost_before = 0, refine_cost_after = 0;  // sum of squared Sampson errors, pixels^2
};

// The EI-Nexus protocol (METHOD.md B 4.1): undistort both point sets with their cameras,
// cv::findEssentialMat(RANSAC, confidence, threshold_px / mean(fx0, fy1, fx0, fy1)), recoverPose
// on every 3x3 block, keep the block with the most inliers. Fewer than 5 points, a failed
// undistortion or no E: success = false. Mismatched sizes or non-finite input throw.
RelativePose estimate_relative_pose(const Points2& px0, const Points2& px1, const Camera& cam0, const Camera& cam1,
                                    const RelativePoseOptions& o = {});

// Minimises sum_i sampson_i^2 over (R, t on the unit sphere), with sampson in pixels of the
// normalised-coordinate error scaled by the mean focal `focal`. Returns the final cost.
double refine_relative_pose(const Points2& x0n, const Points2& x1n, double focal, Eigen::Matrix3d* R,
                            Eigen::Vector3d* t, int iterations, double* initial_cost = nullptr);

Eigen::Matrix3d skew(const Eigen::Vector3d& v);
Eigen::Matrix3d essential_from_pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& t);
// F = K1^-T E K0^-1 for pinhole cameras.
Eigen::Matrix3d fundamental_from_pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& t, const Eigen::Matrix3d& K0,
                                      const Eigen::Matrix3d& K1);

}  // namespace evn::geometry
