#pragma once
// Pose and match metrics of the evaluation (METHOD.md A7, B 4.1). Angles in degrees.
#include <Eigen/Core>
#include <vector>

#include "geometry/fundamental.h"

namespace evn::geometry {

double rotation_error_deg(const Eigen::Matrix3d& R, const Eigen::Matrix3d& R_gt);
// Angle between translation directions, folded for the sign ambiguity: min(e, 180 - e); NaN if
// either vector is zero.
double translation_error_deg(const Eigen::Vector3d& t, const Eigen::Vector3d& t_gt);
// max(R error, t error); the R error alone when the t error is not finite (B 4.1).
double pose_error_deg(const Eigen::Matrix3d& R, const Eigen::Vector3d& t, const Eigen::Matrix3d& R_gt,
                      const Eigen::Vector3d& t_gt);

// AUC of the recall-vs-error curve up to each threshold, by trapezoid, in [0, 1].
// drop_failures = true: non-finite errors are removed first (EI-Nexus); false: they stay in the
// denominator and are never recalled (SuperGlue / LightGlue).
std::vector<double> pose_auc(std::vector<double> errors, const std::vector<double>& thresholds, bool drop_failures);

// Fraction of matches whose Sampson distance under the ground-truth F is below threshold_px.
double epipolar_precision(const Eigen::Matrix3d& F_gt, const Points2& x0, const Points2& x1, double threshold_px);
double inlier_ratio(const std::vector<uint8_t>& mask);

}  // namespace evn::geometry
