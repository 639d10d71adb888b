#pragma once
// Smooth 6-DoF camera trajectories with ground truth at any time (the simulator's motion).
// Poses are T_world_body: X_world = R * X_body + p; t in seconds. Body frame = camera frame of the
// rig's reference camera (x right, y down, z forward, OpenCV).
// Uniform cubic B-splines: position as a plain B-spline of control points, rotation as a cumulative
// B-spline on SO(3) (Kim et al. 1995; Sommer et al. 2020), so both are C2 and velocities are smooth.
#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "core/rng.h"

namespace evn::geometry {

struct Pose {
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();  // R_world_body
  Eigen::Vector3d p = Eigen::Vector3d::Zero();             // body origin in the world, metres
  Eigen::Matrix3d R() const { return q.toRotationMatrix(); }
  Pose inverse() const;
  Pose operator*(const Pose& o) const;  // composition: (this * o).apply(X) = this.apply(o.apply(X))
  Eigen::Vector3d apply(const Eigen::Vector3d& X) const { return q * X + p; }
};

enum class MotionProfile { kHandheld, kDrone, kWalking };
MotionProfile motion_profile_from_name(const std::string& name);  // "handheld", "drone", "walking"
const char* motion_profile_name(MotionProfile m);

struct TrajectoryOptions {
  MotionProfile profile = MotionProfile::kHandheld;
  double seconds = 10;        // covered duration, t in [0, seconds]
  double knot_interval = 0;   // seconds between control points; 0: the profile's default
  // Box the positions stay in (world frame, metres) and the direction the camera looks at on average.
  Eigen::Vector3d box_min{-0.6, -0.3, -0.6}, box_max{0.6, 0.3, 0.6};
  Eigen::Vector3d look{0, 0, 1};
  void check() const;
};

struct MotionStats {
  double mean_speed = 0, max_speed = 0;              // m/s
  double mean_angular = 0, max_angular = 0;          // rad/s
};

class Trajectory {
 public:
  // Random control points with the profile's speeds (handheld ~0.3 m/s and ~30 deg/s, drone ~1.5 m/s
  // with gentle rotation, walking ~1 m/s forward with head bob and yaw), reflected inside the box.
  static Trajectory random(const TrajectoryOptions& o, Rng& rng);
  // From explicit control poses, one per knot_interval, starting one knot before t = 0.
  static Trajectory from_control_points(std::vector<Pose> control, double knot_interval, double seconds);

  Pose at(double t) const;  // t clamped to [0, seconds]
  // Linear (world frame) and angular (body frame) velocity, by central differences of at().
  void velocity(double t, Eigen::Vector3d* v_world, Eigen::Vector3d* w_body) const;
  MotionStats stats(double dt = 0.01) const;
  double seconds() const { return seconds_; }
  const std::vector<Pose>& control_points() const { return control_; }

 private:
  std::vector<Pose> control_;
  double dt_ = 0.25, seconds_ = 0;
};

}  // namespace evn::geometry
