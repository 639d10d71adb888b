#include "geometry/trajectory.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"

namespace evn::geometry {

Pose Pose::inverse() const {
  Pose r;
  r.q = q.conjugate();
  r.p = -(r.q * p);
  return r;
}

Pose Pose::operator*(const Pose& o) const {
  Pose r;
  r.q = (q * o.q).normalized();
  r.p = q * o.p + p;
  return r;
}

MotionProfile motion_profile_from_name(const std::string& n) {
  if (n == "handheld") return MotionProfile::kHandheld;
  if (n == "drone") return MotionProfile::kDrone;
  if (n == "walking") return MotionProfile::kWalking;
  fail("trajectory", "unknown motion profile '", n, "' (expected handheld, drone or walking)");
}

const char* motion_profile_name(MotionProfile m) {
  switch (m) {
    case MotionProfile::kHandheld: return "handheld";
    case MotionProfile::kDrone: return "drone";
    case MotionProfile::kWalking: return "walking";
  }
  return "?";
}

void TrajectoryOptions::check() const {
  if (!(seconds > 0) || knot_interval < 0 || !(box_max.array() >= box_min.array()).all() || !(look.norm() > 0))
    fail("trajectory", "invalid options: seconds ", seconds, ", knot_interval ", knot_interval, ", empty box or zero look");
}

namespace {

Eigen::Vector3d so3_log(const Eigen::Quaterniond& q) {
  const Eigen::AngleAxisd aa(q.normalized());
  double a = aa.angle();
  Eigen::Vector3d ax = aa.axis();
  if (a > M_PI) a -= 2 * M_PI;  // shortest rotation
  return ax * a;
}

Eigen::Quaterniond so3_exp(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-12) return Eigen::Quaterniond(1, 0.5 * w.x(), 0.5 * w.y(), 0.5 * w.z()).normalized();
  return Eigen::Quaterniond(Eigen::AngleAxisd(a, w / a));
}

// Rotation looking along `look` (camera z), with the camera y axis as close to world +y (down) as
// possible, then yaw (about y), pitch (about x) and roll (about z) in the camera frame.
Eigen::Quaterniond look_rotation(const Eigen::Vector3d& look, double yaw, double pitch, double roll) {
  const Eigen::Vector3d z = look.normalized();
  Eigen::Vector3d x = Eigen::Vector3d(0, 1, 0).cross(z);
  if (x.norm() < 1e-6) x = Eigen::Vector3d(1, 0, 0);
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d R;
  R << x, y, z;
  const Eigen::Matrix3d E = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()) *
                             Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitX()) *
                             Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()))
                                .toRotationMatrix();
  return Eigen::Quaterniond(R * E).normalized();
}

double reflect(double v, double lo, double hi) {
  if (hi <= lo) return lo;
  const double span = hi - lo;
  double u = std::fmod(v - lo, 2 * span);
  if (u < 0) u += 2 * span;
  return lo + (u <= span ? u : 2 * span - u);
}

}  // namespace

Trajectory Trajectory::from_control_points(std::vector<Pose> control, double knot_interval, double seconds) {
  if (!(knot_interval > 0) || !(seconds > 0))
    fail("trajectory", "knot interval ", knot_interval, " and duration ", seconds, " must be positive");
  const size_t need = static_cast<size_t>(std::ceil(seconds / knot_interval)) + 3;
  if (control.size() < need)
    fail("trajectory", control.size(), " control points cover less than ", seconds, " s at ", knot_interval,
         " s per knot (need ", need, ")");
  Trajectory t;
  // Consecutive quaternions in the same hemisphere, so the spline takes the short way.
  for (size_t i = 1; i < control.size(); ++i)
    if (control[i].q.dot(control[i - 1].q) < 0) control[i].q.coeffs() *= -1;
  t.control_ = std::move(control);
  t.dt_ = knot_interval;
  t.seconds_ = seconds;
  return t;
}

Trajectory Trajectory::random(const TrajectoryOptions& o, Rng& rng) {
  o.check();
  // Per profile: knot spacing, position step per knot (m), angle limits (rad).
  double knot = 0.25, step = 0.08, yaw_lim = 0.35, pitch_lim = 0.25, roll_lim = 0.15, ang_step = 0.12;
  Eigen::Vector3d drift = Eigen::Vector3d::Zero();
  switch (o.profile) {
    case MotionProfile::kHandheld: break;
    case MotionProfile::kDrone:
      knot = 0.4, step = 0.35, yaw_lim = 0.3, pitch_lim = 0.12, roll_lim = 0.08, ang_step = 0.06;
      break;
    case MotionProfile::kWalking:
      knot = 0.3, step = 0.05, yaw_lim = 0.3, pitch_lim = 0.08, roll_lim = 0.05, ang_step = 0.08;
      drift = o.look.normalized() * 0.3;  // forward motion (m per knot, ~1 m/s), reflected in the box
      break;
  }
  if (o.knot_interval > 0) knot = o.knot_interval;
  const size_t n = static_cast<size_t>(std::ceil(o.seconds / knot)) + 3;
  std::vector<Pose> c(n);
  Eigen::Vector3d pos = 0.5 * (o.box_min + o.box_max), raw = pos;
  double yaw = 0, pitch = 0, roll = 0, bob_phase = rng.uniform(0, 2 * M_PI);
  for (size_t i = 0; i < n; ++i) {
    raw += step * Eigen::Vector3d(rng.normal(), 0.5 * rng.normal(), rng.normal()) + drift;
    for (int k = 0; k < 3; ++k) pos[k] = reflect(raw[k], o.box_min[k], o.box_max[k]);
    Eigen::Vector3d p = pos;
    if (o.profile == MotionProfile::kWalking) p.y() += 0.03 * std::sin(bob_phase + 2 * M_PI * 1.8 * knot * i);
    yaw = std::clamp(yaw + ang_step * rng.normal(), -yaw_lim, yaw_lim);
    pitch = std::clamp(pitch + ang_step * rng.normal(), -pitch_lim, pitch_lim);
    roll = std::clamp(roll + 0.5 * ang_step * rng.normal(), -roll_lim, roll_lim);
    c[i].p = p;
    c[i].q = look_rotation(o.look, yaw, pitch, roll);
  }
  return from_control_points(std::move(c), knot, o.seconds);
}

Pose Trajectory::at(double t) const {
  t = std::clamp(t, 0.0, seconds_);
  // Segment i spans [i dt, (i + 1) dt] and uses control points i .. i + 3 (the first is one knot
  // before t = 0).
  const double s = t / dt_;
  size_t i = static_cast<size_t>(std::floor(s));
  if (i + 3 >= control_.size()) i = control_.size() - 4;
  const double u = s - static_cast<double>(i), u2 = u * u, u3 = u2 * u;
  // Uniform cubic B-spline basis, and its cumulative form for SO(3).
  const double b0 = (1 - 3 * u + 3 * u2 - u3) / 6, b1 = (4 - 6 * u2 + 3 * u3) / 6, b2 = (1 + 3 * u + 3 * u2 - 3 * u3) / 6,
               b3 = u3 / 6;
  const double c1 = b1 + b2 + b3, c2 = b2 + b3, c3 = b3;
  Pose r;
  r.p = b0 * control_[i].p + b1 * control_[i + 1].p + b2 * control_[i + 2].p + b3 * control_[i + 3].p;
  Eigen::Quaterniond q = control_[i].q;
  const double cs[3] = {c1, c2, c3};
  for (int j = 1; j <= 3; ++j) {
    const Eigen::Vector3d d = so3_log(control_[i + j - 1].q.conjugate() * control_[i + j].q);
    q = q * so3_exp(cs[j - 1] * d);
  }
  r.q = q.normalized();
  return r;
}

void Trajectory::velocity(double t, Eigen::Vector3d* v, Eigen::Vector3d* w) const {
  const double h = 1e-4;
  const double a = std::max(0.0, t - h), b = std::min(seconds_, t + h);
  const Pose pa = at(a), pb = at(b);
  if (v) *v = (pb.p - pa.p) / (b - a);
  if (w) *w = so3_log(pa.q.conjugate() * pb.q) / (b - a);
}

MotionStats Trajectory::stats(double dt) const {
  MotionStats s;
  int n = 0;
  for (double t = 0; t <= seconds_; t += dt, ++n) {
    Eigen::Vector3d v, w;
    velocity(t, &v, &w);
    s.mean_speed += v.norm();
    s.mean_angular += w.norm();
    s.max_speed = std::max(s.max_speed, v.norm());
    s.max_angular = std::max(s.max_angular, w.norm());
  }
  if (n) {
    s.mean_speed /= n;
    s.mean_angular /= n;
  }
  return s;
}

}  // namespace evn::geometry
