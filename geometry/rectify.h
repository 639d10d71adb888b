#pragma once
// Kalibr camchain calibration (MVSEC's camchain-imucam-<scene>.yaml) and the rectification it
// describes. A rectified pixel is u_rect ~ P_rect[:, :3] R_rect X for a raw-camera point X
// (R_rect rotates raw camera coordinates into the rectified frame; P_rect's 4th column, the stereo
// baseline, does not move pixels of a single camera). Pixel centres at integers (OpenCV).
#include <Eigen/Core>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "geometry/camera.h"

namespace evn::geometry {

struct KalibrCamera {
  // camera_model pinhole + distortion_model radtan -> kRadTan, equidistant -> kKB4 (OpenCV fisheye),
  // none / absent -> kPinhole.
  Camera camera;
  bool has_rectification = false;  // rectification_matrix and projection_matrix present
  Eigen::Matrix3d R_rect = Eigen::Matrix3d::Identity();
  Eigen::Matrix<double, 3, 4> P_rect = Eigen::Matrix<double, 3, 4>::Zero();
};

// Reads camera `cam` ("cam0", "cam1", ...); throws naming the file, the key and the value.
KalibrCamera read_kalibr_camera(const std::string& path, const std::string& cam = "cam0");
// Writes one camera as a Kalibr camchain (atomic), in the layout read_kalibr_camera reads.
void write_kalibr_camchain(const std::string& path, const std::vector<KalibrCamera>& cams);

// Forward maps, MVSEC's <scene>_left_{x,y}_map.txt layout: raw pixel (x, y) goes to rectified
// (mx[y W + x], my[y W + x]); NaN where the pixel does not undistort (beyond 90 degrees).
void rectify_forward_maps(const KalibrCamera& c, std::vector<float>* mx, std::vector<float>* my);
// Inverse maps for cv::remap of raw images into the rectified image (out_w x out_h): OpenCV's
// fisheye::initUndistortRectifyMap for equidistant, initUndistortRectifyMap otherwise, as
// EI-Nexus' MVSEC_rectify.py builds them. CV_32FC1.
void rectify_inverse_maps(const KalibrCamera& c, int out_w, int out_h, cv::Mat* mx, cv::Mat* my);

// A map as text: `height` lines of `width` numbers (numpy.savetxt / loadtxt layout).
std::vector<float> read_map_text(const std::string& path, int width, int height);
void write_map_text(const std::string& path, const std::vector<float>& m, int width, int height);

}  // namespace evn::geometry
