#include "geometry/fundamental.h"

#include <Eigen/Dense>
#include <cmath>
#include <algorithm>

namespace evn::geometry {

double sampson_distance(const Eigen::Matrix3d& F, const Eigen::Vector2d& x0, const Eigen::Vector2d& x1) {
  const Eigen::Vector3d a = x0.homogeneous(), b = x1.homogeneous();
  const Eigen::Vector3d Fa = F * a, Ftb = F.transpose() * b;
  const double e = b.dot(Fa);
  const double d = Fa.x() * Fa.x() + Fa.y() * Fa.y() + Ftb.x() * Ftb.x() + Ftb.y() * Ftb.y();
  return d > 0 ? std::abs(e) / std::sqrt(d) : std::numeric_limits<double>::infinity();
}

double symmetric_epipolar_distance(const Eigen::Matrix3d& F, const Eigen::Vector2d& x0, const Eigen::Vector2d& x1) {
  const Eigen::Vector3d a = x0.homogeneous(), b = x1.homogeneous();
  const Eigen::Vector3d l1 = F * a, l0 = F.transpose() * b;
  const double e = b.dot(l1);
  const double d1 = l1.head<2>().squaredNorm(), d0 = l0.head<2>().squaredNorm();
  if (!(d1 > 0) || !(d0 > 0)) return std::numeric_limits<double>::infinity();
  return std::sqrt(0.5 * (e * e / d1 + e * e / d0));
}

double epipolar_confidence(const Eigen::Matrix3d& F, const Eigen::Vector2d& x0, const Eigen::Vector2d& x1) {
  return std::exp(-sampson_distance(F, x0, x1));
}

namespace {

Eigen::Matrix3d normaliser(const Points2& p, const int* idx, int n) {
  Eigen::Vector2d c = Eigen::Vector2d::Zero();
  for (int i = 0; i < n; ++i) c += p[static_cast<size_t>(idx ? idx[i] : i)];
  c /= n;
  double d = 0;
  for (int i = 0; i < n; ++i) d += (p[static_cast<size_t>(idx ? idx[i] : i)] - c).norm();
  d /= n;
  const double s = d > 1e-12 ? std::sqrt(2.0) / d : 1.0;
  Eigen::Matrix3d T;
  T << s, 0, -s * c.x(), 0, s, -s * c.y(), 0, 0, 1;
  return T;
}

// Rows of the epipolar constraint x1^T F x0 = 0 on normalised points.
Eigen::MatrixXd constraint_matrix(const Points2& x0, const Points2& x1, const int* idx, int n,
                                  const Eigen::Matrix3d& T0, const Eigen::Matrix3d& T1) {
  Eigen::MatrixXd A(n, 9);
  for (int i = 0; i < n; ++i) {
    const size_t k = static_cast<size_t>(idx ? idx[i] : i);
    const Eigen::Vector3d a = T0 * x0[k].homogeneous(), b = T1 * x1[k].homogeneous();
    A.row(i) << b.x() * a.x(), b.x() * a.y(), b.x(), b.y() * a.x(), b.y() * a.y(), b.y(), a.x(), a.y(), 1;
  }
  return A;
}

template <class V>
Eigen::Matrix3d to_mat(const V& f) {
  Eigen::Matrix3d F;
  F << f(0), f(1), f(2), f(3), f(4), f(5), f(6), f(7), f(8);
  return F;
}

Eigen::Matrix3d finish(const Eigen::Matrix3d& Fn, const Eigen::Matrix3d& T0, const Eigen::Matrix3d& T1) {
  Eigen::Matrix3d F = T1.transpose() * Fn * T0;
  return F / F.norm();
}

// Real roots of c3 a^3 + c2 a^2 + c1 a + c0 (closed form; falls back to lower degree).
// Writes them to r, returns how many (no heap: RANSAC calls it per sample).
int real_cubic_roots(double c3, double c2, double c1, double c0, double r[3]) {
  int n = 0;
  const double scale = std::abs(c0) + std::abs(c1) + std::abs(c2) + std::abs(c3);
  if (!(scale > 0)) return 0;
  if (std::abs(c3) < 1e-14 * scale) {
    if (std::abs(c2) > 1e-14 * scale) {
      const double disc = c1 * c1 - 4 * c2 * c0;
      if (disc >= 0) {
        r[n++] = (-c1 + std::sqrt(disc)) / (2 * c2);
        r[n++] = (-c1 - std::sqrt(disc)) / (2 * c2);
      }
    } else if (std::abs(c1) > 1e-14 * scale) {
      r[n++] = -c0 / c1;
    }
    return n;
  }
  // Depressed cubic y^3 + p y + q = 0 with a = y - b/3.
  const double b = c2 / c3, c = c1 / c3, d = c0 / c3;
  const double p = c - b * b / 3, q = 2 * b * b * b / 27 - b * c / 3 + d;
  const double disc = q * q / 4 + p * p * p / 27;
  if (disc > 0) {
    const double sq = std::sqrt(disc);
    r[n++] = std::cbrt(-q / 2 + sq) + std::cbrt(-q / 2 - sq) - b / 3;
  } else {
    const double m = 2 * std::sqrt(std::max(-p / 3, 0.0));
    const double th = m > 0 ? std::acos(std::clamp(3 * q / (p * m), -1.0, 1.0)) / 3 : 0;
    for (int k = 0; k < 3; ++k) r[n++] = m * std::cos(th - 2 * M_PI * k / 3) - b / 3;
  }
  // One Newton polish step each: the closed form loses digits for clustered roots.
  for (int k = 0; k < n; ++k) {
    double& a = r[k];
    const double f = ((c3 * a + c2) * a + c1) * a + c0, df = (3 * c3 * a + 2 * c2) * a + c1;
    if (std::abs(df) > 0) a -= f / df;
  }
  return n;
}

int solve_7(const Points2& x0, const Points2& x1, const int* idx, std::vector<Eigen::Matrix3d>* out) {
  const Eigen::Matrix3d T0 = normaliser(x0, idx, 7), T1 = normaliser(x1, idx, 7);
  // A (7x9) on the stack: RANSAC solves this 10,000 times per pair when few matches fit one F.
  double A[7][9];
  for (int i = 0; i < 7; ++i) {
    const size_t k = static_cast<size_t>(idx ? idx[i] : i);
    const Eigen::Vector3d a = T0 * x0[k].homogeneous(), b = T1 * x1[k].homogeneous();
    const double r[9] = {b.x() * a.x(), b.x() * a.y(), b.x(), b.y() * a.x(), b.y() * a.y(), b.y(), a.x(), a.y(), 1};
    std::copy_n(r, 9, A[i]);
  }
  // Null space of A by Gauss-Jordan elimination with full pivoting: the 7 pivot columns become the
  // identity, and each of the 2 free columns f gives a null vector (x_f = 1, x_pivot(k) = -A[k][f]).
  int pivot_col[7];
  bool used[9] = {};
  double first = 0;
  for (int k = 0; k < 7; ++k) {
    int pr = k, pc = -1;
    double best = -1;
    for (int i = k; i < 7; ++i)
      for (int j = 0; j < 9; ++j)
        if (!used[j] && std::abs(A[i][j]) > best) best = std::abs(A[i][j]), pr = i, pc = j;
    if (k == 0) first = best;
    if (!(best > 1e-10 * first)) return 0;  // rank below 7: a degenerate sample
    if (pr != k)
      for (int j = 0; j < 9; ++j) std::swap(A[k][j], A[pr][j]);
    used[pc] = true;
    pivot_col[k] = pc;
    const double inv = 1.0 / A[k][pc];
    for (int j = 0; j < 9; ++j) A[k][j] *= inv;
    for (int i = 0; i < 7; ++i) {
      if (i == k || A[i][pc] == 0) continue;
      const double f = A[i][pc];
      for (int j = 0; j < 9; ++j) A[i][j] -= f * A[k][j];
    }
  }
  int free_col[2], nf = 0;
  for (int j = 0; j < 9; ++j)
    if (!used[j]) free_col[nf++] = j;
  Eigen::Matrix<double, 9, 1> n1 = Eigen::Matrix<double, 9, 1>::Zero(), n2 = n1;
  n1(free_col[0]) = 1;
  n2(free_col[1]) = 1;
  for (int k = 0; k < 7; ++k) {
    n1(pivot_col[k]) = -A[k][free_col[0]];
    n2(pivot_col[k]) = -A[k][free_col[1]];
  }
  const Eigen::Matrix3d F1 = to_mat(n1), F2 = to_mat(n2);
  // det(a F1 + (1 - a) F2) = c3 a^3 + c2 a^2 + c1 a + c0, from 4 samples of the cubic.
  auto det_at = [&](double a) { return (a * F1 + (1 - a) * F2).determinant(); };
  const double d0 = det_at(0), d1 = det_at(1), dm = det_at(-1), d2 = det_at(2);
  const double c0 = d0;
  const double c2 = (d1 + dm) / 2 - d0;
  const double c3 = (d2 - 2 * d1 + d0 - 2 * c2) / 6;  // from the third finite difference
  const double c1 = d1 - c0 - c2 - c3;
  double roots[3];
  const int nr = real_cubic_roots(c3, c2, c1, c0, roots);
  int n = 0;
  for (int k = 0; k < nr; ++k) {
    const double a = roots[k];
    const Eigen::Matrix3d Fn = a * F1 + (1 - a) * F2;
    if (!Fn.allFinite()) continue;
    out->push_back(finish(Fn, T0, T1));
    ++n;
  }
  return n;
}

bool solve_n(const Points2& x0, const Points2& x1, const int* idx, int n, Eigen::Matrix3d* F) {
  if (n < 8) return false;
  const Eigen::Matrix3d T0 = normaliser(x0, idx, n), T1 = normaliser(x1, idx, n);
  const Eigen::MatrixXd A = constraint_matrix(x0, x1, idx, n, T0, T1);
  // Normal equations A^T A (9x9) keep the cost O(n) for large n.
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> es(A.transpose() * A);
  const Eigen::VectorXd ev = es.eigenvalues();
  if (!(ev(1) > 1e-12 * std::max(ev(8), 1e-300))) return false;  // two-dimensional null space: degenerate
  Eigen::Matrix3d Fn = to_mat(es.eigenvectors().col(0));
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(Fn, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Vector3d s = svd.singularValues();
  s(2) = 0;  // rank 2
  Fn = svd.matrixU() * s.asDiagonal() * svd.matrixV().transpose();
  *F = finish(Fn, T0, T1);
  return F->allFinite();
}

struct FundamentalEstimator {
  using Model = Eigen::Matrix3d;
  const Points2& x0;
  const Points2& x1;
  bool seven;
  std::vector<double> pts;  // x0, y0, x1, y1 per correspondence, for the batch residuals
  FundamentalEstimator(const Points2& a, const Points2& b, bool s) : x0(a), x1(b), seven(s) {
    pts.reserve(4 * a.size());
    for (size_t i = 0; i < a.size(); ++i) pts.insert(pts.end(), {a[i].x(), a[i].y(), b[i].x(), b[i].y()});
  }
  int sample_size() const { return seven ? 7 : 8; }
  int num_data() const { return static_cast<int>(x0.size()); }
  int generate(const std::vector<int>& s, std::vector<Model>* models) const {
    if (seven) return solve_7(x0, x1, s.data(), models);
    Model F;
    if (!solve_n(x0, x1, s.data(), 8, &F)) return 0;
    models->push_back(F);
    return 1;
  }
  double residual(const Model& F, int i) const {
    return sampson_distance(F, x0[static_cast<size_t>(i)], x1[static_cast<size_t>(i)]);
  }
  // Squared Sampson distances of points [b, e), err^2 / d (+inf where d = 0), with F unpacked into
  // scalars: a loop the compiler vectorises, with one division and no square root per point.
  void squared_residuals(const Model& F, int b, int e, double* out) const {
    const double f00 = F(0, 0), f01 = F(0, 1), f02 = F(0, 2), f10 = F(1, 0), f11 = F(1, 1), f12 = F(1, 2),
                 f20 = F(2, 0), f21 = F(2, 1), f22 = F(2, 2);
    const double* p = pts.data();
    for (int i = b; i < e; ++i) {
      const double x = p[4 * i], y = p[4 * i + 1], u = p[4 * i + 2], v = p[4 * i + 3];
      const double a0 = f00 * x + f01 * y + f02, a1 = f10 * x + f11 * y + f12, a2 = f20 * x + f21 * y + f22;
      const double b0 = f00 * u + f10 * v + f20, b1 = f01 * u + f11 * v + f21;
      const double err = u * a0 + v * a1 + a2, d = a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1;
      out[i - b] = d > 0 ? err * err / d : std::numeric_limits<double>::infinity();
    }
  }
  bool refine(const std::vector<int>& inl, Model* F) const {
    return solve_n(x0, x1, inl.data(), static_cast<int>(inl.size()), F);
  }
};

void check_points(const char* op, const Points2& x0, const Points2& x1) {
  if (x0.size() != x1.size()) fail(op, "x0 has ", x0.size(), " points, x1 has ", x1.size());
  for (size_t i = 0; i < x0.size(); ++i)
    if (!x0[i].allFinite() || !x1[i].allFinite())
      fail(op, "correspondence ", i, " has a non-finite coordinate (", x0[i].x(), ", ", x0[i].y(), ") -> (",
           x1[i].x(), ", ", x1[i].y(), ")");
}

}  // namespace

int fundamental_7point(const Points2& x0, const Points2& x1, std::vector<Eigen::Matrix3d>* F) {
  check_points("fundamental_7point", x0, x1);
  if (x0.size() != 7) fail("fundamental_7point", "needs exactly 7 correspondences, got ", x0.size());
  return solve_7(x0, x1, nullptr, F);
}

int fundamental_8point(const Points2& x0, const Points2& x1, Eigen::Matrix3d* F) {
  check_points("fundamental_8point", x0, x1);
  if (x0.size() < 8) fail("fundamental_8point", "needs at least 8 correspondences, got ", x0.size());
  return solve_n(x0, x1, nullptr, static_cast<int>(x0.size()), F) ? 1 : 0;
}

FundamentalResult estimate_fundamental(const Points2& x0, const Points2& x1, const FundamentalOptions& o) {
  o.check();
  check_points("estimate_fundamental", x0, x1);
  FundamentalResult r;
  if (x0.size() < 8) return r;
  FundamentalEstimator est(x0, x1, o.use_7point);
  Rng rng(o.seed);
  r.stats = ransac(est, o.ransac, rng, &r.F);
  r.success = r.stats.success;
  return r;
}

}  // namespace evn::geometry
