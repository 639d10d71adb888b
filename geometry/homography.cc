#include "geometry/homography.h"

#include <Eigen/Dense>
#include <array>
#include <cmath>

#include "core/error.h"

namespace evn::geometry {

void HomographySamplerOptions::check() const {
  if (!(patch_ratio > 0 && patch_ratio <= 1) || perspective_amplitude_x < 0 || perspective_amplitude_y < 0 ||
      scaling_amplitude < 0 || max_angle < 0 || n_scales < 1 || n_angles < 1)
    fail("sample_homography", "invalid options patch_ratio=", patch_ratio, " perspective=(",
         perspective_amplitude_x, ", ", perspective_amplitude_y, ") scaling=", scaling_amplitude,
         " max_angle=", max_angle, " n_scales=", n_scales, " n_angles=", n_angles);
}

namespace {
// TensorFlow's truncated_normal: resample until within two standard deviations.
double truncated_normal(Rng& rng, double mean, double stddev) {
  for (;;) {
    const double z = rng.normal();
    if (std::abs(z) <= 2) return mean + stddev * z;
  }
}
using Quad = std::array<Eigen::Vector2d, 4>;
bool inside_unit(const Quad& q) {
  for (const auto& p : q)
    if (p.x() < 0 || p.x() > 1 || p.y() < 0 || p.y() > 1) return false;
  return true;
}
Eigen::Vector2d centre(const Quad& q) { return (q[0] + q[1] + q[2] + q[3]) / 4; }
}  // namespace

Eigen::Matrix3d sample_homography(int width, int height, const HomographySamplerOptions& o, Rng& rng) {
  o.check();
  if (width < 2 || height < 2) fail("sample_homography", "image size ", width, "x", height, " too small");
  const double m = (1 - o.patch_ratio) / 2, p = o.patch_ratio;
  // Corners in unit coordinates (x right, y down): the centred patch, then its perturbed copy.
  const Quad src{Eigen::Vector2d(m, m), Eigen::Vector2d(m, m + p), Eigen::Vector2d(m + p, m + p), Eigen::Vector2d(m + p, m)};
  Quad dst = src;
  if (o.perspective) {
    // No artifacts (SuperPoint): amplitudes are capped at the margin, so with 2-sigma truncation
    // the perturbed corners stay inside the image (0.2 becomes 0.1 at patch ratio 0.8).
    const double ax = std::min(o.perspective_amplitude_x, m), ay = std::min(o.perspective_amplitude_y, m);
    const double py = truncated_normal(rng, 0, ay / 2);
    const double hl = truncated_normal(rng, 0, ax / 2);
    const double hr = truncated_normal(rng, 0, ax / 2);
    dst[0] += Eigen::Vector2d(hl, py);
    dst[1] += Eigen::Vector2d(hl, -py);
    dst[2] += Eigen::Vector2d(hr, py);
    dst[3] += Eigen::Vector2d(hr, -py);
  }
  if (o.scaling) {
    std::vector<Quad> ok{dst};  // scale 1 is always a candidate, as in SuperPoint
    const Eigen::Vector2d c = centre(dst);
    for (int i = 0; i < o.n_scales; ++i) {
      const double s = truncated_normal(rng, 1, o.scaling_amplitude / 2);
      Quad q;
      for (int k = 0; k < 4; ++k) q[k] = (dst[k] - c) * s + c;
      if (inside_unit(q)) ok.push_back(q);
    }
    dst = ok[rng.below(ok.size())];
  }
  if (o.translation) {
    double tminx = 1, tminy = 1, tmaxx = 1, tmaxy = 1;
    for (const auto& q : dst) {
      tminx = std::min(tminx, q.x());
      tminy = std::min(tminy, q.y());
      tmaxx = std::min(tmaxx, 1 - q.x());
      tmaxy = std::min(tmaxy, 1 - q.y());
    }
    const Eigen::Vector2d t(rng.uniform(-std::max(tminx, 0.0), std::max(tmaxx, 0.0)),
                            rng.uniform(-std::max(tminy, 0.0), std::max(tmaxy, 0.0)));
    for (auto& q : dst) q += t;
  }
  if (o.rotation) {
    std::vector<Quad> ok{dst};  // angle 0 is always a candidate, as in SuperPoint
    const Eigen::Vector2d c = centre(dst);
    for (int i = 0; i < o.n_angles; ++i) {
      const double a = o.n_angles == 1 ? 0 : -o.max_angle + 2 * o.max_angle * i / (o.n_angles - 1);
      const Eigen::Matrix2d R = Eigen::Rotation2Dd(a).toRotationMatrix();
      Quad q;
      for (int k = 0; k < 4; ++k) q[k] = R * (dst[k] - c) + c;
      if (inside_unit(q)) ok.push_back(q);
    }
    dst = ok[rng.below(ok.size())];
  }
  // Pixel coordinates with centres at integers: u = x * W - 0.5.
  std::vector<Eigen::Vector2d> a, b;
  for (int k = 0; k < 4; ++k) {
    a.emplace_back(src[k].x() * width - 0.5, src[k].y() * height - 0.5);
    b.emplace_back(dst[k].x() * width - 0.5, dst[k].y() * height - 0.5);
  }
  return homography_from_points(a, b);
}

Eigen::Matrix3d homography_from_points(const std::vector<Eigen::Vector2d>& src,
                                       const std::vector<Eigen::Vector2d>& dst) {
  const size_t n = src.size();
  if (n != dst.size()) fail("homography_from_points", "src has ", n, " points, dst ", dst.size());
  if (n < 4) fail("homography_from_points", "need at least 4 correspondences, got ", n);
  auto normaliser = [](const std::vector<Eigen::Vector2d>& p) {
    Eigen::Vector2d c = Eigen::Vector2d::Zero();
    for (const auto& x : p) c += x;
    c /= static_cast<double>(p.size());
    double d = 0;
    for (const auto& x : p) d += (x - c).norm();
    d /= static_cast<double>(p.size());
    const double s = d > 1e-12 ? std::sqrt(2.0) / d : 1.0;
    Eigen::Matrix3d T;
    T << s, 0, -s * c.x(), 0, s, -s * c.y(), 0, 0, 1;
    return T;
  };
  const Eigen::Matrix3d Ta = normaliser(src), Tb = normaliser(dst);
  Eigen::MatrixXd A(2 * n, 9);
  for (size_t i = 0; i < n; ++i) {
    if (!src[i].allFinite() || !dst[i].allFinite()) fail("homography_from_points", "point ", i, " is not finite");
    const Eigen::Vector3d x = Ta * src[i].homogeneous(), y = Tb * dst[i].homogeneous();
    A.row(2 * i) << 0, 0, 0, -y.z() * x.transpose(), y.y() * x.transpose();
    A.row(2 * i + 1) << y.z() * x.transpose(), 0, 0, 0, -y.x() * x.transpose();
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
  const Eigen::VectorXd sv = svd.singularValues();
  if (sv(7) < 1e-10 * sv(0)) fail("homography_from_points", "degenerate configuration (collinear or repeated points)");
  const Eigen::VectorXd h = svd.matrixV().col(8);
  Eigen::Matrix3d Hn;
  Hn << h(0), h(1), h(2), h(3), h(4), h(5), h(6), h(7), h(8);
  Eigen::Matrix3d H = Tb.inverse() * Hn * Ta;
  return H / H(2, 2);
}

Eigen::Matrix3d compose(const Eigen::Matrix3d& second, const Eigen::Matrix3d& first) { return second * first; }

Eigen::Matrix3d invert_homography(const Eigen::Matrix3d& H) {
  const double det = H.determinant();
  if (!std::isfinite(det) || !(std::abs(det) > 1e-12 * std::pow(H.norm(), 3)))
    fail("invert_homography", "matrix is singular (det ", det, ")");
  Eigen::Matrix3d Hi = H.inverse();
  return std::abs(Hi(2, 2)) > 1e-12 ? Eigen::Matrix3d(Hi / Hi(2, 2)) : Hi;
}

bool warp_point(const Eigen::Matrix3d& H, const Eigen::Vector2d& x, Eigen::Vector2d* y) {
  const Eigen::Vector3d h = H * x.homogeneous();
  if (!(std::abs(h.z()) > 1e-12) || !h.allFinite()) {
    *y = Eigen::Vector2d::Constant(std::nan(""));
    return false;
  }
  *y = h.hnormalized();
  return true;
}

std::vector<Eigen::Vector2d> warp_points(const Eigen::Matrix3d& H, const std::vector<Eigen::Vector2d>& x) {
  std::vector<Eigen::Vector2d> y(x.size());
  for (size_t i = 0; i < x.size(); ++i) warp_point(H, x[i], &y[i]);
  return y;
}

bool in_field_of_view(const Eigen::Vector2d& x, int width, int height) {
  return x.allFinite() && x.x() >= -0.5 && x.y() >= -0.5 && x.x() < width - 0.5 && x.y() < height - 0.5;
}

}  // namespace evn::geometry
