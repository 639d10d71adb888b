#pragma once
// Synthetic two-view scenes with known geometry (tests, benchmarks, sanity checks of estimators).
#include <Eigen/Geometry>

#include "core/rng.h"
#include "geometry/camera.h"
#include "geometry/fundamental.h"

namespace evn::geometry {

struct TwoViewScene {
  Camera cam0, cam1;
  Eigen::Matrix3d R;  // X1 = R X0 + t
  Eigen::Vector3d t;  // unit
  Points2 x0, x1;     // pixels; entries past num_inliers are outliers
  size_t num_inliers = 0;
};

inline Camera pinhole(int w, int h, double f) {
  Camera c;
  c.width = w;
  c.height = h;
  c.fx = c.fy = f;
  c.cx = w / 2.0 - 0.5;
  c.cy = h / 2.0 - 0.5;
  return c;
}

// n points at depths 2..8 seen by both cameras; pixel noise sigma; a fraction of outliers
// replaced by uniform random pixels.
inline TwoViewScene make_scene(Rng& rng, size_t n, double noise_px, double outlier_fraction, Camera cam0,
                               Camera cam1) {
  TwoViewScene s;
  s.cam0 = cam0;
  s.cam1 = cam1;
  const Eigen::Vector3d axis = Eigen::Vector3d(rng.normal(), rng.normal(), rng.normal()).normalized();
  s.R = Eigen::AngleAxisd(rng.uniform(0.05, 0.3), axis).toRotationMatrix();
  s.t = Eigen::Vector3d(rng.uniform(-1, 1), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)).normalized();
  const size_t n_out = static_cast<size_t>(outlier_fraction * n);
  while (s.x0.size() < n - n_out) {
    Eigen::Vector3d b;
    const Eigen::Vector2d p(rng.uniform(0, cam0.width - 1), rng.uniform(0, cam0.height - 1));
    if (!cam0.unproject(p, &b) || b.z() <= 0.1) continue;
    const Eigen::Vector3d X0 = b / b.z() * rng.uniform(2, 8);
    Eigen::Vector2d q0, q1;
    if (!cam0.project(X0, &q0) || !cam1.project(s.R * X0 + s.t, &q1) || !cam1.in_image(q1)) continue;
    s.x0.push_back(q0 + noise_px * Eigen::Vector2d(rng.normal(), rng.normal()));
    s.x1.push_back(q1 + noise_px * Eigen::Vector2d(rng.normal(), rng.normal()));
  }
  s.num_inliers = s.x0.size();
  while (s.x0.size() < n) {
    s.x0.emplace_back(rng.uniform(0, cam0.width - 1), rng.uniform(0, cam0.height - 1));
    s.x1.emplace_back(rng.uniform(0, cam1.width - 1), rng.uniform(0, cam1.height - 1));
  }
  return s;
}

}  // namespace evn::geometry
