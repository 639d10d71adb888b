#include "geometry/camera.h"

#include <Eigen/Dense>
#include <cmath>

#include "core/error.h"

namespace evn::geometry {

const char* camera_model_name(CameraModel m) {
  switch (m) {
    case CameraModel::kPinhole: return "pinhole";
    case CameraModel::kRadTan: return "radtan";
    case CameraModel::kKB4: return "kb4";
  }
  return "?";
}

void Camera::check() const {
  bool finite = std::isfinite(fx) && std::isfinite(fy) && std::isfinite(cx) && std::isfinite(cy);
  for (double d : dist) finite = finite && std::isfinite(d);
  if (width <= 0 || height <= 0 || !(fx > 0) || !(fy > 0) || !finite)
    fail("camera", camera_model_name(model), " camera invalid: size ", width, "x", height, " fx=", fx,
         " fy=", fy, " cx=", cx, " cy=", cy, " (need positive size and focal lengths, finite values)");
}

Eigen::Matrix3d Camera::K() const {
  Eigen::Matrix3d k;
  k << fx, 0, cx, 0, fy, cy, 0, 0, 1;
  return k;
}

namespace {

Eigen::Vector2d radtan(const std::array<double, 4>& d, const Eigen::Vector2d& x, Eigen::Matrix2d* J) {
  const double k1 = d[0], k2 = d[1], p1 = d[2], p2 = d[3];
  const double X = x.x(), Y = x.y(), r2 = X * X + Y * Y, rad = 1 + k1 * r2 + k2 * r2 * r2;
  if (J) {
    const double drad = 2 * k1 + 4 * k2 * r2;  // d rad / d r2 * 2
    (*J)(0, 0) = rad + X * drad * X + 2 * p1 * Y + 6 * p2 * X;
    (*J)(0, 1) = X * drad * Y + 2 * p1 * X + 2 * p2 * Y;
    (*J)(1, 0) = Y * drad * X + 2 * p1 * X + 2 * p2 * Y;
    (*J)(1, 1) = rad + Y * drad * Y + 6 * p1 * Y + 2 * p2 * X;
  }
  return {X * rad + 2 * p1 * X * Y + p2 * (r2 + 2 * X * X), Y * rad + p1 * (r2 + 2 * Y * Y) + 2 * p2 * X * Y};
}

double kb4_theta_d(const std::array<double, 4>& d, double t, double* dt) {
  const double t2 = t * t;
  const double poly = 1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])));
  if (dt) *dt = 1 + t2 * (3 * d[0] + t2 * (5 * d[1] + t2 * (7 * d[2] + t2 * 9 * d[3])));
  return t * poly;
}

}  // namespace

bool Camera::project(const Eigen::Vector3d& X, Eigen::Vector2d* px) const {
  if (!X.allFinite()) return false;
  Eigen::Vector2d xd;
  if (model == CameraModel::kKB4) {
    const double r = std::hypot(X.x(), X.y());
    if (r == 0 && X.z() <= 0) return false;
    const double theta = std::atan2(r, X.z());
    const double td = kb4_theta_d(dist, theta, nullptr);
    xd = r > 1e-12 ? Eigen::Vector2d(td * X.x() / r, td * X.y() / r) : Eigen::Vector2d(X.x() / X.z(), X.y() / X.z());
  } else {
    if (X.z() <= 0) return false;
    const Eigen::Vector2d xn(X.x() / X.z(), X.y() / X.z());
    xd = model == CameraModel::kRadTan ? radtan(dist, xn, nullptr) : xn;
  }
  *px = Eigen::Vector2d(fx * xd.x() + cx, fy * xd.y() + cy);
  return px->allFinite();
}

bool Camera::unproject(const Eigen::Vector2d& px, Eigen::Vector3d* bearing) const {
  if (!px.allFinite()) return false;
  const Eigen::Vector2d xd((px.x() - cx) / fx, (px.y() - cy) / fy);
  if (model == CameraModel::kKB4) {
    const double td = xd.norm();
    double t = td;  // Newton on theta_d(theta) = td
    for (int i = 0; i < 30; ++i) {
      double dt;
      const double f = kb4_theta_d(dist, t, &dt) - td;
      if (std::abs(dt) < 1e-12) return false;
      t -= f / dt;
      if (std::abs(f) < 1e-15) break;
    }
    if (!std::isfinite(t) || std::abs(kb4_theta_d(dist, t, nullptr) - td) > 1e-9) return false;
    const double s = td > 1e-15 ? std::sin(t) / td : 1.0;
    *bearing = Eigen::Vector3d(xd.x() * s, xd.y() * s, std::cos(t)).normalized();
    return true;
  }
  Eigen::Vector2d xn = xd;
  if (model == CameraModel::kRadTan) {
    for (int i = 0; i < 30; ++i) {  // Gauss-Newton on radtan(xn) = xd
      Eigen::Matrix2d J;
      const Eigen::Vector2d r = radtan(dist, xn, &J) - xd;
      if (r.norm() < 1e-15) break;
      xn -= J.partialPivLu().solve(r);
      if (!xn.allFinite()) return false;
    }
    if ((radtan(dist, xn, nullptr) - xd).norm() > 1e-9) return false;
  }
  *bearing = Eigen::Vector3d(xn.x(), xn.y(), 1).normalized();
  return true;
}

bool Camera::undistort(const Eigen::Vector2d& px, Eigen::Vector2d* xn) const {
  Eigen::Vector3d b;
  if (!unproject(px, &b) || b.z() <= 1e-12) return false;
  *xn = Eigen::Vector2d(b.x() / b.z(), b.y() / b.z());
  return true;
}

Camera Camera::scaled(double sx, double sy) const {
  if (!(sx > 0) || !(sy > 0)) fail("camera", "scale factors must be positive, got ", sx, ", ", sy);
  Camera c = *this;
  c.fx *= sx;
  c.fy *= sy;
  c.cx = (cx + 0.5) * sx - 0.5;
  c.cy = (cy + 0.5) * sy - 0.5;
  c.width = static_cast<int>(std::lround(width * sx));
  c.height = static_cast<int>(std::lround(height * sy));
  return c;
}

Camera Camera::cropped(int x0, int y0, int w, int h) const {
  if (x0 < 0 || y0 < 0 || w <= 0 || h <= 0 || x0 + w > width || y0 + h > height)
    fail("camera", "crop (", x0, ", ", y0, ") ", w, "x", h, " outside the ", width, "x", height, " image");
  Camera c = *this;
  c.cx -= x0;
  c.cy -= y0;
  c.width = w;
  c.height = h;
  return c;
}

}  // namespace evn::geometry
