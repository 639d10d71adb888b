#pragma once
// Homographies on pixel coordinates: x2 ~ H x1 (homogeneous), x = (u, v, 1).
#include <Eigen/Core>
#include <vector>

#include "core/rng.h"

namespace evn::geometry {

// The paper's sampler (SuperPoint's sample_homography, no artifacts): a centred patch of
// patch_ratio of the image is perturbed by perspective, scaling, rotation and translation so that
// it stays inside the image (perspective amplitudes are capped at the margin (1 - ratio) / 2 for
// that); H maps original pixels to warped pixels (x_warped = H x).
struct HomographySamplerOptions {
  double patch_ratio = 0.8;
  double perspective_amplitude_x = 0.2, perspective_amplitude_y = 0.2;
  double scaling_amplitude = 0.1;
  double max_angle = 1.0;  // radians
  int n_scales = 5, n_angles = 25;
  bool perspective = true, scaling = true, rotation = true, translation = true;
  void check() const;
};

Eigen::Matrix3d sample_homography(int width, int height, const HomographySamplerOptions& o, Rng& rng);

// H from 4 or more correspondences (DLT, normalised); throws on fewer than 4 or degenerate input.
Eigen::Matrix3d homography_from_points(const std::vector<Eigen::Vector2d>& src,
                                       const std::vector<Eigen::Vector2d>& dst);
Eigen::Matrix3d compose(const Eigen::Matrix3d& second, const Eigen::Matrix3d& first);  // second * first
Eigen::Matrix3d invert_homography(const Eigen::Matrix3d& H);  // throws when singular
// Returns false (and NaN) for points mapped to infinity.
bool warp_point(const Eigen::Matrix3d& H, const Eigen::Vector2d& x, Eigen::Vector2d* y);
std::vector<Eigen::Vector2d> warp_points(const Eigen::Matrix3d& H, const std::vector<Eigen::Vector2d>& x);
// Field of view: the warped point lies in [-0.5, W - 0.5) x [-0.5, H - 0.5) (pixel centres at integers).
bool in_field_of_view(const Eigen::Vector2d& x, int width, int height);

}  // namespace evn::geometry
