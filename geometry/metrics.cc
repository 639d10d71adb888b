#include "geometry/metrics.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "core/error.h"

namespace evn::geometry {

namespace { constexpr double kDeg = 180.0 / M_PI; }

double rotation_error_deg(const Eigen::Matrix3d& R, const Eigen::Matrix3d& R_gt) {
  const double c = std::clamp(((R.transpose() * R_gt).trace() - 1) / 2, -1.0, 1.0);
  return std::abs(std::acos(c)) * kDeg;
}

double translation_error_deg(const Eigen::Vector3d& t, const Eigen::Vector3d& t_gt) {
  const double n = t.norm() * t_gt.norm();
  if (!(n > 0)) return std::nan("");
  const double e = std::acos(std::clamp(t.dot(t_gt) / n, -1.0, 1.0)) * kDeg;
  return std::min(e, 180 - e);
}

double pose_error_deg(const Eigen::Matrix3d& R, const Eigen::Vector3d& t, const Eigen::Matrix3d& R_gt,
                      const Eigen::Vector3d& t_gt) {
  const double er = rotation_error_deg(R, R_gt), et = translation_error_deg(t, t_gt);
  return std::isfinite(et) ? std::max(er, et) : er;
}

std::vector<double> pose_auc(std::vector<double> errors, const std::vector<double>& thresholds, bool drop_failures) {
  for (double t : thresholds)
    if (!(t > 0)) fail("pose_auc", "thresholds must be positive, got ", t);
  for (double& e : errors)
    if (std::isnan(e)) e = std::numeric_limits<double>::infinity();  // NaN counts as a failure
  if (drop_failures)
    errors.erase(std::remove_if(errors.begin(), errors.end(), [](double e) { return !std::isfinite(e); }), errors.end());
  std::sort(errors.begin(), errors.end());
  const size_t n = errors.size();
  std::vector<double> out;
  for (double thr : thresholds) {
    if (n == 0) {
      out.push_back(0);
      continue;
    }
    // Curve points (0, 0), (e_i, (i+1)/n) for e_i < thr, closed at (thr, last recall).
    double area = 0, pe = 0, pr = 0;
    for (size_t i = 0; i < n && errors[i] < thr; ++i) {
      const double r = static_cast<double>(i + 1) / static_cast<double>(n);
      area += (errors[i] - pe) * (r + pr) / 2;
      pe = errors[i];
      pr = r;
    }
    area += (thr - pe) * pr;  // flat to the threshold (trapezoid of equal heights)
    out.push_back(area / thr);
  }
  return out;
}

double epipolar_precision(const Eigen::Matrix3d& F_gt, const Points2& x0, const Points2& x1, double threshold_px) {
  if (x0.size() != x1.size()) fail("epipolar_precision", "x0 has ", x0.size(), " points, x1 has ", x1.size());
  if (x0.empty()) return 0;
  size_t good = 0;
  for (size_t i = 0; i < x0.size(); ++i) good += sampson_distance(F_gt, x0[i], x1[i]) < threshold_px;
  return static_cast<double>(good) / static_cast<double>(x0.size());
}

double inlier_ratio(const std::vector<uint8_t>& mask) {
  if (mask.empty()) return 0;
  size_t c = 0;
  for (uint8_t m : mask) c += m != 0;
  return static_cast<double>(c) / static_cast<double>(mask.size());
}

}  // namespace evn::geometry
