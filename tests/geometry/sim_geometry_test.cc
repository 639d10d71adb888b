// Trajectories (B-spline identities, smoothness, profiles) and the ray-cast renderer (a textured
// point lands where the camera model projects it; depth matches the plane).
#include <gtest/gtest.h>

#include <cmath>

#include "core/error.h"
#include "core/parallel.h"
#include "geometry/scene.h"
#include "geometry/trajectory.h"

using namespace evn;
using namespace evn::geometry;

namespace {

Eigen::Quaterniond rot_exp(const Eigen::Vector3d& w) {
  const double a = w.norm();
  return a < 1e-15 ? Eigen::Quaterniond::Identity() : Eigen::Quaterniond(Eigen::AngleAxisd(a, w / a));
}

}  // namespace

// A uniform cubic B-spline reproduces linear functions: control p_k = a + k b gives
// p(t) = a + (1 + t / dt) b (the first control point sits one knot before t = 0); the cumulative
// SO(3) spline of constant increments turns at a constant rate.
TEST(Trajectory, SplineReproducesLinearMotionAndConstantRotationRate) {
  const double dt = 0.2, T = 1.0;
  const Eigen::Vector3d a(0.1, -0.2, 0.3), b(0.05, 0.02, -0.01), w(0.3, -0.5, 0.2);  // w in rad/s
  std::vector<Pose> c;
  for (int k = 0; k < 9; ++k) {
    Pose p;
    p.p = a + k * b;
    p.q = rot_exp(w * (k * dt));
    c.push_back(p);
  }
  const Trajectory tr = Trajectory::from_control_points(c, dt, T);
  for (double t : {0.0, 0.03, 0.2, 0.37, 0.6, 0.99, 1.0}) {
    const Pose p = tr.at(t);
    EXPECT_NEAR((p.p - (a + (1 + t / dt) * b)).norm(), 0, 1e-12) << t;
    const Eigen::Quaterniond want = rot_exp(w * (t + dt));
    EXPECT_NEAR(p.q.angularDistance(want), 0, 1e-9) << t;
    Eigen::Vector3d v, om;
    tr.velocity(t, &v, &om);
    EXPECT_NEAR((v - b / dt).norm(), 0, 1e-6) << t;
    EXPECT_NEAR((om - w).norm(), 0, 1e-5) << t;
  }
  EXPECT_THROW(Trajectory::from_control_points(std::vector<Pose>(3), dt, T), Error);
}

TEST(Trajectory, RandomProfilesAreSmoothBoundedAndSeeded) {
  for (MotionProfile m : {MotionProfile::kHandheld, MotionProfile::kDrone, MotionProfile::kWalking}) {
    TrajectoryOptions o;
    o.profile = m;
    o.seconds = 6;
    Rng r1(5), r2(5);
    const Trajectory a = Trajectory::random(o, r1), b = Trajectory::random(o, r2);
    EXPECT_EQ((a.at(2.5).p - b.at(2.5).p).norm(), 0) << motion_profile_name(m);
    const MotionStats s = a.stats();
    // Realistic speeds: centimetres to a few metres per second, a few to ~60 degrees per second.
    EXPECT_GT(s.mean_speed, 0.02) << motion_profile_name(m);
    EXPECT_LT(s.max_speed, 4.0) << motion_profile_name(m);
    EXPECT_GT(s.mean_angular, 0.01) << motion_profile_name(m);
    EXPECT_LT(s.max_angular, 2.5) << motion_profile_name(m);
    // Velocity is continuous across knots (C2 spline): no jumps at the knot times.
    const double dt = 0.25;
    for (double t = dt; t < o.seconds - dt; t += dt) {
      Eigen::Vector3d v0, v1, w0, w1;
      a.velocity(t - 1e-3, &v0, &w0);
      a.velocity(t + 1e-3, &v1, &w1);
      EXPECT_LT((v1 - v0).norm(), 0.02) << motion_profile_name(m) << " t " << t;
      EXPECT_LT((w1 - w0).norm(), 0.05) << motion_profile_name(m) << " t " << t;
    }
    // Inside the box (B-spline convex hull), allowing the walking head bob.
    for (double t = 0; t <= o.seconds; t += 0.1) {
      const Eigen::Vector3d p = a.at(t).p;
      EXPECT_TRUE((p.array() >= o.box_min.array() - 0.04).all() && (p.array() <= o.box_max.array() + 0.04).all())
          << motion_profile_name(m) << " t " << t << ": " << p.transpose();
    }
  }
}

// One plane at z = 3 m textured with a Gaussian blob; wherever the camera (KB4 distortion, rotated
// and translated) sees it, the rendered blob's centroid is the camera's projection of the blob's
// world point, and the depth map holds the point's z in the camera frame.
TEST(Renderer, TexturePointLandsOnItsProjectionAndDepthMatches) {
  const int tw = 64, th = 64;
  const double s0 = 40.5, t0 = 20.5, sig = 1.5;
  std::vector<float> tex(static_cast<size_t>(tw) * th);
  for (int y = 0; y < th; ++y)
    for (int x = 0; x < tw; ++x) {
      const double r2 = std::pow(x + 0.5 - s0, 2) + std::pow(y + 0.5 - t0, 2);
      tex[static_cast<size_t>(y) * tw + x] = static_cast<float>(0.05 + 0.9 * std::exp(-r2 / (2 * sig * sig)));
    }
  Scene sc;
  sc.textures.emplace_back("blob", tw, th, tex);
  sc.ambient = 0;
  sc.background = 0;
  TexturedPlane pl;
  pl.origin = {-1, -1, 3};
  pl.u = {2, 0, 0};
  pl.v = {0, 2, 0};
  sc.planes.push_back(pl);
  const Eigen::Vector3d Xw = pl.origin + (s0 / tw) * pl.u + (t0 / th) * pl.v;
  Camera cam;
  cam.model = CameraModel::kKB4;
  cam.width = 200;
  cam.height = 150;
  cam.fx = 150;
  cam.fy = 152;
  cam.cx = 99.2;
  cam.cy = 76.1;
  cam.dist = {0.03, -0.01, 0.004, -0.001};
  for (int trial = 0; trial < 3; ++trial) {
    Pose T;  // T_world_cam
    T.q = Eigen::Quaterniond(Eigen::AngleAxisd(0.1 * trial - 0.05, Eigen::Vector3d(0.3, 1, 0.1).normalized()));
    T.p = Eigen::Vector3d(0.05 * trial, -0.1, -0.4 + 0.2 * trial);
    Eigen::Vector2d want;
    const Eigen::Vector3d Xc = T.inverse().apply(Xw);
    ASSERT_TRUE(cam.project(Xc, &want));
    ASSERT_TRUE(cam.in_image(want));
    for (int ss : {1, 3}) {
      const Renderer r(cam, {ss});
      std::vector<float> img(static_cast<size_t>(cam.width) * cam.height), depth(img.size());
      r.render(sc, T, img.data(), depth.data());
      // Centroid of (value - floor) over a window around the brightest pixel.
      size_t best = 0;
      for (size_t i = 0; i < img.size(); ++i)
        if (img[i] > img[best]) best = i;
      const int bx = static_cast<int>(best % cam.width), by = static_cast<int>(best / cam.width);
      double sw = 0, sx = 0, sy = 0;
      for (int y = by - 6; y <= by + 6; ++y)
        for (int x = bx - 6; x <= bx + 6; ++x) {
          if (x < 0 || y < 0 || x >= cam.width || y >= cam.height) continue;
          const double wv = std::max(0.0, img[static_cast<size_t>(y) * cam.width + x] - 0.1);
          sw += wv;
          sx += wv * x;
          sy += wv * y;
        }
      const Eigen::Vector2d got(sx / sw, sy / sw);
      EXPECT_LT((got - want).norm(), 0.25) << "trial " << trial << " ss " << ss << ": rendered " << got.transpose()
                                          << ", projected " << want.transpose();
      const int px = static_cast<int>(std::lround(want.x())), py = static_cast<int>(std::lround(want.y()));
      EXPECT_NEAR(depth[static_cast<size_t>(py) * cam.width + px], Xc.z(), 0.02) << "trial " << trial;
    }
  }
}

TEST(Renderer, DeterministicAcrossThreadsAndAntialiased) {
  // A fine checkerboard far away: supersampling + mip levels give the mean, not aliasing noise.
  const int n = 256;
  std::vector<float> tex(static_cast<size_t>(n) * n);
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) tex[static_cast<size_t>(y) * n + x] = ((x + y) & 1) ? 1.f : 0.f;
  Scene sc;
  sc.textures.emplace_back("checker", n, n, tex);
  sc.ambient = 0;
  TexturedPlane pl;
  pl.origin = {-10, -10, 8};  // 20 m wide: ~2.5 texels per pixel
  pl.u = {20, 0, 0};
  pl.v = {0, 20, 0};
  sc.planes.push_back(pl);
  Camera cam;
  cam.width = 64;
  cam.height = 48;
  cam.fx = cam.fy = 40;
  cam.cx = 31.5;
  cam.cy = 23.5;
  const Renderer r(cam, {2});
  std::vector<float> a(64 * 48), b(64 * 48);
  set_num_threads(1);
  r.render(sc, Pose(), a.data());
  set_num_threads(2);
  r.render(sc, Pose(), b.data());
  set_num_threads(0);
  EXPECT_EQ(a, b);
  for (int y = 10; y < 38; ++y)
    for (int x = 10; x < 54; ++x) EXPECT_NEAR(a[static_cast<size_t>(y) * 64 + x], 0.5, 0.08) << x << "," << y;
}
