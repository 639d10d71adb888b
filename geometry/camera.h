#pragma once
// Cameras. Pixel coordinates (u, v): u right, v down, integer values at pixel centres (OpenCV).
// Projection of a camera-frame point X (z forward): normalised x = X/Z, distorted by the model,
// then u = fx * xd + cx, v = fy * yd + cy.
//   kRadTan: dist = (k1, k2, p1, p2), OpenCV / Basalt "pinhole-radtan8" without k3..k6.
//   kKB4:    dist = (k1, k2, k3, k4), Kannala-Brandt: theta_d = theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8),
//            xd = theta_d * X / r with r = |(X, Y)| (valid beyond 90 degrees).
#include <Eigen/Core>
#include <array>
#include <string>

namespace evn::geometry {

enum class CameraModel { kPinhole, kRadTan, kKB4 };
const char* camera_model_name(CameraModel m);

struct Camera {
  CameraModel model = CameraModel::kPinhole;
  int width = 0, height = 0;
  double fx = 1, fy = 1, cx = 0, cy = 0;
  std::array<double, 4> dist{0, 0, 0, 0};

  void check() const;  // positive size and focal lengths, finite values
  Eigen::Matrix3d K() const;
  // Pixel of camera-frame point X; false when it cannot be imaged (behind a pinhole camera, NaN).
  bool project(const Eigen::Vector3d& X, Eigen::Vector2d* px) const;
  // Unit bearing of a pixel (inverse of project up to scale); false if the undistortion fails.
  bool unproject(const Eigen::Vector2d& px, Eigen::Vector3d* bearing) const;
  // Undistorted normalised pinhole coordinates (X/Z, Y/Z); false for rays at or beyond 90 degrees.
  bool undistort(const Eigen::Vector2d& px, Eigen::Vector2d* xn) const;
  bool in_image(const Eigen::Vector2d& px) const {  // pixel centres at integers: [-0.5, W - 0.5)
    return px.x() >= -0.5 && px.y() >= -0.5 && px.x() < width - 0.5 && px.y() < height - 0.5;
  }
  // Intrinsics for an image resized by (sx, sy): u' = (u + 0.5) sx - 0.5 (pixel-centre convention).
  Camera scaled(double sx, double sy) const;
  // Intrinsics for the crop whose top-left pixel is (x0, y0) of this image, size w x h.
  Camera cropped(int x0, int y0, int w, int h) const;
};

}  // namespace evn::geometry
