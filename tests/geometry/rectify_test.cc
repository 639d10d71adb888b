// Kalibr camchain reading/writing and rectification maps: the forward maps (ours, for events) and
// the inverse maps (OpenCV's, for images) must be inverses of each other for both distortion
// models; an identity rectification of a pinhole camera is the identity; map text round trips.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "geometry/rectify.h"

using namespace evn;
using namespace evn::geometry;

namespace {

std::string tmp(const std::string& name) {
  const auto d = std::filesystem::temp_directory_path() / "evn_rectify_test";
  std::filesystem::create_directories(d);
  return (d / name).string();
}

void write(const std::string& path, const std::string& s) { std::ofstream(path) << s; }

KalibrCamera davis(CameraModel m) {
  KalibrCamera k;
  Camera& c = k.camera;
  c.model = m;
  c.width = 346, c.height = 260;
  c.fx = 226.38, c.fy = 226.15, c.cx = 173.65, c.cy = 133.73;
  c.dist = m == CameraModel::kKB4 ? std::array<double, 4>{-0.048, 0.0113, -0.0554, 0.0215}
                                  : std::array<double, 4>{-0.33, 0.11, 0.0006, -0.0008};
  k.has_rectification = true;
  k.R_rect = Eigen::AngleAxisd(0.015, Eigen::Vector3d(0.3, -0.2, 1).normalized()).toRotationMatrix();
  k.P_rect << 199.65, 0, 177.43, 0, 0, 199.65, 126.81, 0, 0, 0, 1, 0;
  return k;
}

float bilinear(const cv::Mat& m, double x, double y) {
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const double fx = x - x0, fy = y - y0;
  auto at = [&](int yy, int xx) { return static_cast<double>(m.at<float>(yy, xx)); };
  return static_cast<float>((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1)) +
                            fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)));
}

}  // namespace

// The layout of a Kalibr camchain as MVSEC ships it: flow lists wrapped over lines, block lists of rows.
TEST(Kalibr, ReadsMvsecStyleCamchain) {
  const std::string p = tmp("camchain-imucam-indoor_flying.yaml");
  write(p, R"(cam0:
  T_cam_imu:
  - [0.9998771896957381, -0.015128404695721132, -0.004091075349566317, -0.002760732198752687]
  - [0.015081690576531692, 0.9998233340761795, -0.011217987615716542, -0.001652095229536009]
  - [0.004260062852482415, 0.011154909598696812, 0.99992871, -0.017829494499329843]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.048031442223833355, 0.011330957517194437, -0.055378166304281135,
    0.021500973881459395]
  distortion_model: equidistant
  intrinsics: [226.38018519795807, 226.15002947047415, 173.6470807871759, 133.73271487507847]
  projection_matrix:
  - [199.6530123165822, 0.0, 177.43276376280926, 0.0]
  - [0.0, 199.6530123165822, 126.81215684365904, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  rectification_matrix:
  - [0.999877311526236, 0.015019439766575743, -0.004447282784398257]
  - [-0.014996983873604017, 0.9998748347535599, 0.005040367172759556]
  - [0.004522429630305261, -0.004973052949604937, 0.9999774079320989]
  resolution: [346, 260]
  rostopic: /davis/left/image_raw
cam1:
  camera_model: pinhole
  intrinsics: [226.0181418548734, 225.7869434267677, 174.5433576736815, 124.21627572590607]
  resolution: [346, 260]
)");
  const KalibrCamera c = read_kalibr_camera(p, "cam0");
  EXPECT_EQ(c.camera.model, CameraModel::kKB4);
  EXPECT_EQ(c.camera.width, 346);
  EXPECT_EQ(c.camera.height, 260);
  EXPECT_DOUBLE_EQ(c.camera.fx, 226.38018519795807);
  EXPECT_DOUBLE_EQ(c.camera.cy, 133.73271487507847);
  EXPECT_DOUBLE_EQ(c.camera.dist[3], 0.021500973881459395);  // the wrapped line
  ASSERT_TRUE(c.has_rectification);
  EXPECT_DOUBLE_EQ(c.R_rect(1, 2), 0.005040367172759556);
  EXPECT_DOUBLE_EQ(c.P_rect(1, 2), 126.81215684365904);
  const KalibrCamera c1 = read_kalibr_camera(p, "cam1");
  EXPECT_EQ(c1.camera.model, CameraModel::kPinhole);
  EXPECT_FALSE(c1.has_rectification);
  try {
    read_kalibr_camera(p, "cam2");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("no camera 'cam2'"), std::string::npos) << e.what();
  }
}

TEST(Kalibr, RoundTripAndBadInput) {
  const std::string p = tmp("roundtrip.yaml");
  const KalibrCamera a = davis(CameraModel::kKB4), b = davis(CameraModel::kRadTan);
  write_kalibr_camchain(p, {a, b});
  for (int i = 0; i < 2; ++i) {
    const KalibrCamera& w = i ? b : a;
    const KalibrCamera r = read_kalibr_camera(p, "cam" + std::to_string(i));
    EXPECT_EQ(r.camera.model, w.camera.model);
    EXPECT_EQ(r.camera.fx, w.camera.fx);
    EXPECT_EQ(r.camera.dist, w.camera.dist);
    EXPECT_EQ((r.R_rect - w.R_rect).norm(), 0);
    EXPECT_EQ((r.P_rect - w.P_rect).norm(), 0);
  }
  auto error_of = [&](const std::string& text) {
    write(p, text);
    try {
      read_kalibr_camera(p, "cam0");
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(error_of("cam0:\n  resolution: [346, 260]\n").find("cam0.intrinsics missing"), std::string::npos);
  EXPECT_NE(error_of("cam0:\n  intrinsics: [1, 2, 3]\n  resolution: [346, 260]\n").find("3 entries, expected 4"),
            std::string::npos);
  EXPECT_NE(error_of("cam0:\n  intrinsics: [1, x, 3, 4]\n  resolution: [346, 260]\n").find("'x' is not a number"),
            std::string::npos);
  EXPECT_NE(error_of("cam0:\n  intrinsics: [1, 1, 3, 4]\n  resolution: [346, 260]\n  distortion_model: fov\n")
                .find("'fov'"),
            std::string::npos);
  EXPECT_NE(error_of("cam0: [unclosed\n").find("not YAML"), std::string::npos);
  EXPECT_NE(error_of("cam0:\n  camera_model: [1, 2]\n").find("[kalibr]"), std::string::npos);  // yaml-cpp's error, ours
  EXPECT_NE(error_of("cam0:\n  intrinsics: [1, 1, 3, 4]\n  resolution: [1e12, 260]\n").find("whole numbers"),
            std::string::npos);
  EXPECT_NE(error_of("just a scalar\n").find("kalibr"), std::string::npos);
  EXPECT_NE(error_of("cam0:\n  intrinsics: [0, 1, 3, 4]\n  resolution: [346, 260]\n").find("camera invalid"),
            std::string::npos);
}

// Forward (raw -> rectified, from our camera model) then OpenCV's inverse map (rectified -> raw)
// returns every raw pixel that stays inside the rectified image, for both distortion models.
TEST(Rectify, ForwardAndInverseMapsAreInverses) {
  for (CameraModel m : {CameraModel::kKB4, CameraModel::kRadTan}) {
    const KalibrCamera k = davis(m);
    std::vector<float> fx, fy;
    rectify_forward_maps(k, &fx, &fy);
    cv::Mat ix, iy;
    rectify_inverse_maps(k, 346, 260, &ix, &iy);
    ASSERT_EQ(ix.cols, 346);
    ASSERT_EQ(ix.rows, 260);
    double worst = 0;
    int checked = 0;
    for (int y = 0; y < 260; y += 3)
      for (int x = 0; x < 346; x += 3) {
        const float u = fx[static_cast<size_t>(y) * 346 + x], v = fy[static_cast<size_t>(y) * 346 + x];
        if (!(u >= 0 && v >= 0 && u < 345 && v < 259)) continue;
        worst = std::max(worst, std::hypot(double(bilinear(ix, u, v)) - x, double(bilinear(iy, u, v)) - y));
        ++checked;
      }
    EXPECT_GT(checked, 5000) << camera_model_name(m);
    EXPECT_LT(worst, 0.02) << camera_model_name(m);  // bilinear interpolation of a smooth map
    // The principal ray lands on P's principal point after R_rect: check one pixel exactly.
    Eigen::Vector2d raw;
    const Eigen::Vector3d ray = k.R_rect.transpose() * Eigen::Vector3d(0, 0, 1);
    ASSERT_TRUE(k.camera.project(ray, &raw));
    const int X = static_cast<int>(std::lround(raw.x())), Y = static_cast<int>(std::lround(raw.y()));
    EXPECT_NEAR(fx[static_cast<size_t>(Y) * 346 + X], k.P_rect(0, 2) + (X - raw.x()) * k.P_rect(0, 0) / k.camera.fx, 0.05);
  }
}

TEST(Rectify, IdentityForAnUndistortedCameraAndMapText) {
  KalibrCamera k = davis(CameraModel::kPinhole);
  k.R_rect.setIdentity();
  k.P_rect.leftCols<3>() = k.camera.K();
  std::vector<float> fx, fy;
  rectify_forward_maps(k, &fx, &fy);
  for (int y = 0; y < 260; y += 7)
    for (int x = 0; x < 346; x += 7) {
      EXPECT_NEAR(fx[static_cast<size_t>(y) * 346 + x], x, 1e-3);
      EXPECT_NEAR(fy[static_cast<size_t>(y) * 346 + x], y, 1e-3);
    }
  const std::string p = tmp("left_x_map.txt");
  write_map_text(p, fx, 346, 260);
  const std::vector<float> back = read_map_text(p, 346, 260);
  ASSERT_EQ(back.size(), fx.size());
  for (size_t i = 0; i < fx.size(); ++i) ASSERT_EQ(back[i], fx[i]) << i;
  EXPECT_THROW(read_map_text(p, 345, 260), Error);
  EXPECT_THROW(read_map_text(p, 346, 259), Error);
  write(p, "1 2\n3 x\n");
  try {
    read_map_text(p, 2, 2);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(":2: 'x'"), std::string::npos) << e.what();
  }
  k.has_rectification = false;
  EXPECT_THROW(rectify_forward_maps(k, &fx, &fy), Error);
}
