#include "geometry/pose.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Dense>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>

namespace evn::geometry {

void RelativePoseOptions::check() const {
  if (!(ransac_threshold_px > 0) || !(confidence > 0 && confidence < 1) || refine_iterations < 0)
    fail("estimate_relative_pose", "invalid options threshold=", ransac_threshold_px, " confidence=", confidence,
         " refine_iterations=", refine_iterations);
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

Eigen::Matrix3d essential_from_pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) { return skew(t) * R; }

Eigen::Matrix3d fundamental_from_pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& t, const Eigen::Matrix3d& K0,
                                      const Eigen::Matrix3d& K1) {
  return K1.inverse().transpose() * essential_from_pose(R, t) * K0.inverse();
}

namespace {

// Sampson error of x1^T [t]x R x0 in normalised coordinates, scaled to pixels by `focal`.
struct SampsonResidual {
  Eigen::Vector2d x0, x1;
  double focal;
  template <class T>
  bool operator()(const T* aa, const T* tv, T* res) const {
    T R[9];
    ceres::AngleAxisToRotationMatrix(aa, R);  // column-major
    const Eigen::Matrix<T, 3, 3> Rm = Eigen::Map<const Eigen::Matrix<T, 3, 3>>(R);
    Eigen::Matrix<T, 3, 3> S;
    S << T(0), -tv[2], tv[1], tv[2], T(0), -tv[0], -tv[1], tv[0], T(0);
    const Eigen::Matrix<T, 3, 3> E = S * Rm;
    const Eigen::Matrix<T, 3, 1> a(T(x0.x()), T(x0.y()), T(1)), b(T(x1.x()), T(x1.y()), T(1));
    const Eigen::Matrix<T, 3, 1> Ea = E * a, Etb = E.transpose() * b;
    const T e = b.dot(Ea);
    const T d = Ea(0) * Ea(0) + Ea(1) * Ea(1) + Etb(0) * Etb(0) + Etb(1) * Etb(1) + T(1e-30);
    res[0] = T(focal) * e / ceres::sqrt(d);
    return true;
  }
};

double sampson_cost(const Points2& x0n, const Points2& x1n, double focal, const Eigen::Matrix3d& R,
                    const Eigen::Vector3d& t) {
  const Eigen::Matrix3d E = essential_from_pose(R, t);
  double c = 0;
  for (size_t i = 0; i < x0n.size(); ++i) {
    const double s = focal * sampson_distance(E, x0n[i], x1n[i]);
    c += s * s;
  }
  return c;
}

}  // namespace

double refine_relative_pose(const Points2& x0n, const Points2& x1n, double focal, Eigen::Matrix3d* R,
                            Eigen::Vector3d* t, int iterations, double* initial_cost) {
  if (x0n.size() != x1n.size()) fail("refine_relative_pose", "point counts differ: ", x0n.size(), " vs ", x1n.size());
  const double before = sampson_cost(x0n, x1n, focal, *R, *t);
  if (initial_cost) *initial_cost = before;
  if (x0n.size() < 5 || iterations == 0) return before;
  double aa[3], tv[3];
  const Eigen::Matrix<double, 3, 3, Eigen::ColMajor> Rc = *R;
  ceres::RotationMatrixToAngleAxis(Rc.data(), aa);
  const Eigen::Vector3d tn = t->normalized();
  for (int i = 0; i < 3; ++i) tv[i] = tn(i);
  ceres::Problem problem;
  for (size_t i = 0; i < x0n.size(); ++i)
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<SampsonResidual, 1, 3, 3>(
                                 new SampsonResidual{x0n[i], x1n[i], focal}),
                             nullptr, aa, tv);
  problem.SetManifold(tv, new ceres::SphereManifold<3>());
  ceres::Solver::Options so;
  so.max_num_iterations = iterations;
  so.linear_solver_type = ceres::DENSE_QR;
  so.num_threads = 1;  // deterministic
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  Eigen::Matrix<double, 3, 3, Eigen::ColMajor> Rn;
  ceres::AngleAxisToRotationMatrix(aa, Rn.data());
  const Eigen::Vector3d tnew(tv[0], tv[1], tv[2]);
  const double after = sampson_cost(x0n, x1n, focal, Rn, tnew);
  if (!(after <= before)) return before;  // never worse than the start
  *R = Rn;
  *t = tnew.normalized();
  return after;
}

RelativePose estimate_relative_pose(const Points2& px0, const Points2& px1, const Camera& cam0, const Camera& cam1,
                                    const RelativePoseOptions& o) {
  o.check();
  cam0.check();
  cam1.check();
  if (px0.size() != px1.size())
    fail("estimate_relative_pose", "px0 has ", px0.size(), " points, px1 has ", px1.size());
  for (size_t i = 0; i < px0.size(); ++i)
    if (!px0[i].allFinite() || !px1[i].allFinite())
      fail("estimate_relative_pose", "correspondence ", i, " has a non-finite coordinate");
  RelativePose r;
  const size_t n = px0.size();
  if (n < 5) return r;
  Points2 x0n(n), x1n(n);
  std::vector<cv::Point2d> a(n), b(n);
  for (size_t i = 0; i < n; ++i) {
    if (!cam0.undistort(px0[i], &x0n[i]) || !cam1.undistort(px1[i], &x1n[i])) return r;
    a[i] = cv::Point2d(x0n[i].x(), x0n[i].y());
    b[i] = cv::Point2d(x1n[i].x(), x1n[i].y());
  }
  const double focal = (cam0.fx + cam1.fy + cam0.fx + cam1.fy) / 4;  // B 4.1's mean([K0.fx, K1.fy, ...])
  const double thr = o.ransac_threshold_px / focal;
  cv::Mat mask;
  cv::Mat E;
  try {
    E = cv::findEssentialMat(a, b, cv::Mat::eye(3, 3, CV_64F), cv::RANSAC, o.confidence, thr, mask);
  } catch (const cv::Exception&) {
    return r;  // degenerate input OpenCV refuses: a reported failure
  }
  if (E.empty() || E.cols != 3 || E.rows % 3 != 0) return r;
  int best = -1;
  for (int k = 0; k < E.rows / 3; ++k) {
    cv::Mat Ek = E.rowRange(3 * k, 3 * k + 3).clone(), R, t, m = mask.clone();
    int good = 0;
    try {
      good = cv::recoverPose(Ek, a, b, cv::Mat::eye(3, 3, CV_64F), R, t, 1e9, m);
    } catch (const cv::Exception&) {
      continue;
    }
    if (good > best) {
      best = good;
      cv::cv2eigen(R, r.R);
      cv::Mat tt = t.reshape(1, 3);
      r.t = Eigen::Vector3d(tt.at<double>(0), tt.at<double>(1), tt.at<double>(2));
      r.inlier_mask.assign(n, 0);
      for (size_t i = 0; i < n; ++i) r.inlier_mask[i] = m.at<uint8_t>(static_cast<int>(i)) != 0;
    }
  }
  if (best < 0) return r;
  r.num_inliers = 0;
  for (uint8_t v : r.inlier_mask) r.num_inliers += v;
  r.success = r.t.allFinite() && r.R.allFinite();
  if (r.success && o.refine && r.num_inliers >= 5) {
    Points2 i0, i1;
    for (size_t i = 0; i < n; ++i)
      if (r.inlier_mask[i]) {
        i0.push_back(x0n[i]);
        i1.push_back(x1n[i]);
      }
    r.refine_cost_after = refine_relative_pose(i0, i1, focal, &r.R, &r.t, o.refine_iterations, &r.refine_cost_before);
  }
  return r;
}

}  // namespace evn::geometry
