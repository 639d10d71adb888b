#pragma once
// Fundamental matrix: x1^T F x0 = 0 for pixel points x0 (image 0) and x1 (image 1), homogeneous.
// Residual (and RANSAC threshold) = Sampson distance in pixels (first-order geometric error).
#include <Eigen/Core>
#include <vector>

#include "core/rng.h"
#include "geometry/ransac.h"

namespace evn::geometry {

using Points2 = std::vector<Eigen::Vector2d>;

double sampson_distance(const Eigen::Matrix3d& F, const Eigen::Vector2d& x0, const Eigen::Vector2d& x1);
// sqrt of the mean of both squared point-to-epipolar-line distances, pixels.
double symmetric_epipolar_distance(const Eigen::Matrix3d& F, const Eigen::Vector2d& x0, const Eigen::Vector2d& x1);
// The self-distillation confidence of METHOD.md A6: C = exp(-sampson_distance).
double epipolar_confidence(const Eigen::Matrix3d& F, const Eigen::Vector2d& x0, const Eigen::Vector2d& x1);

// Minimal and linear solvers (Hartley-normalised); return the number of solutions written.
int fundamental_7point(const Points2& x0, const Points2& x1, std::vector<Eigen::Matrix3d>* F);
int fundamental_8point(const Points2& x0, const Points2& x1, Eigen::Matrix3d* F);  // n >= 8, rank 2

struct FundamentalOptions {
  RansacOptions ransac;     // threshold in pixels (Sampson), default 1.0 px, confidence 0.999
  bool use_7point = true;   // minimal 7-point samples (else 8-point samples)
  uint64_t seed = 0;
  void check() const { ransac.check(); }
};

struct FundamentalResult {
  bool success = false;
  Eigen::Matrix3d F = Eigen::Matrix3d::Zero();  // unit Frobenius norm
  RansacStats stats;
};

// Throws on mismatched sizes or non-finite coordinates; fewer than 8 points or degenerate data give
// success = false.
FundamentalResult estimate_fundamental(const Points2& x0, const Points2& x1, const FundamentalOptions& o = {});

}  // namespace evn::geometry
