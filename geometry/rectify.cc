#include "geometry/rectify.h"

#include <yaml-cpp/yaml.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <sstream>

#include "core/error.h"
#include "core/file_io.h"

namespace evn::geometry {

namespace {

double num(const YAML::Node& n, const std::string& file, const std::string& key) {
  try {
    const double v = n.as<double>();
    if (!std::isfinite(v)) fail("kalibr", file, ": ", key, " = ", v, " is not finite");
    return v;
  } catch (const YAML::Exception&) {
    fail("kalibr", file, ": ", key, " = '", YAML::Dump(n), "' is not a number");
  }
}

// A flat list of `n` numbers, or (rows > 0) a list of `rows` lists of n / rows numbers.
std::vector<double> numbers(const YAML::Node& c, const std::string& file, const std::string& cam, const std::string& key,
                            size_t n, size_t rows = 0) {
  const YAML::Node v = c[key];
  const std::string where = cam + "." + key;
  if (!v || !v.IsSequence()) fail("kalibr", file, ": ", where, " missing or not a list");
  std::vector<double> out;
  if (rows == 0) {
    if (v.size() != n) fail("kalibr", file, ": ", where, " has ", v.size(), " entries, expected ", n);
    for (size_t i = 0; i < n; ++i) out.push_back(num(v[i], file, where));
    return out;
  }
  if (v.size() != rows) fail("kalibr", file, ": ", where, " has ", v.size(), " rows, expected ", rows);
  for (size_t r = 0; r < rows; ++r) {
    if (!v[r].IsSequence() || v[r].size() != n / rows)
      fail("kalibr", file, ": ", where, " row ", r, " is not a list of ", n / rows, " numbers");
    for (size_t i = 0; i < n / rows; ++i) out.push_back(num(v[r][i], file, where));
  }
  return out;
}

KalibrCamera read_camera(const YAML::Node& root, const std::string& path, const std::string& cam);

}  // namespace

KalibrCamera read_kalibr_camera(const std::string& path, const std::string& cam) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    fail("kalibr", path, ": cannot open");
  } catch (const YAML::Exception& e) {
    fail("kalibr", path, ": not YAML: ", e.what());
  }
  try {
    return read_camera(root, path, cam);
  } catch (const YAML::Exception& e) {  // a node of an unexpected kind (a list where a string belongs, ...)
    fail("kalibr", path, ": ", cam, ": ", e.what());
  }
}

namespace {

KalibrCamera read_camera(const YAML::Node& root, const std::string& path, const std::string& cam) {
  const YAML::Node c = root[cam];
  if (!c || !c.IsMap()) fail("kalibr", path, ": no camera '", cam, "'");
  KalibrCamera k;
  const std::string model = c["camera_model"] ? c["camera_model"].as<std::string>() : "pinhole";
  if (model != "pinhole") fail("kalibr", path, ": ", cam, ".camera_model = '", model, "', only pinhole is supported");
  const std::string dm = c["distortion_model"] ? c["distortion_model"].as<std::string>() : "none";
  const std::vector<double> in = numbers(c, path, cam, "intrinsics", 4), res = numbers(c, path, cam, "resolution", 2);
  Camera& cm = k.camera;
  cm.fx = in[0], cm.fy = in[1], cm.cx = in[2], cm.cy = in[3];
  for (double r : res)
    if (!(r >= 1 && r <= 1 << 16) || r != std::floor(r))
      fail("kalibr", path, ": ", cam, ".resolution [", res[0], ", ", res[1], "]: expected whole numbers in [1, 65536]");
  cm.width = static_cast<int>(res[0]), cm.height = static_cast<int>(res[1]);
  if (dm == "radtan" || dm == "equidistant") {
    cm.model = dm == "radtan" ? CameraModel::kRadTan : CameraModel::kKB4;
    const std::vector<double> d = numbers(c, path, cam, "distortion_coeffs", 4);
    for (size_t i = 0; i < 4; ++i) cm.dist[i] = d[i];
  } else if (dm != "none") {
    fail("kalibr", path, ": ", cam, ".distortion_model = '", dm, "' (supported: radtan, equidistant, none)");
  }
  try {
    cm.check();
  } catch (const std::exception& e) {
    fail("kalibr", path, ": ", cam, ": ", e.what());
  }
  if (c["rectification_matrix"] && c["projection_matrix"]) {
    const std::vector<double> R = numbers(c, path, cam, "rectification_matrix", 9, 3),
                              P = numbers(c, path, cam, "projection_matrix", 12, 3);
    for (int i = 0; i < 9; ++i) k.R_rect(i / 3, i % 3) = R[static_cast<size_t>(i)];
    for (int i = 0; i < 12; ++i) k.P_rect(i / 4, i % 4) = P[static_cast<size_t>(i)];
    if ((k.R_rect.transpose() * k.R_rect - Eigen::Matrix3d::Identity()).norm() > 1e-4)
      fail("kalibr", path, ": ", cam, ".rectification_matrix is not a rotation");
    if (!(k.P_rect(0, 0) > 0) || !(k.P_rect(1, 1) > 0) || k.P_rect(2, 2) != 1)
      fail("kalibr", path, ": ", cam, ".projection_matrix is not [[f, 0, c, b], [0, f, c, 0], [0, 0, 1, 0]]");
    k.has_rectification = true;
  }
  return k;
}

}  // namespace

void write_kalibr_camchain(const std::string& path, const std::vector<KalibrCamera>& cams) {
  YAML::Emitter y;
  y.SetDoublePrecision(17);
  y << YAML::BeginMap;
  for (size_t i = 0; i < cams.size(); ++i) {
    const KalibrCamera& k = cams[i];
    const Camera& c = k.camera;
    auto flow = [&](std::initializer_list<double> v) {
      y << YAML::Flow << YAML::BeginSeq;
      for (double x : v) y << x;
      y << YAML::EndSeq;
    };
    y << YAML::Key << "cam" + std::to_string(i) << YAML::Value << YAML::BeginMap;
    y << YAML::Key << "camera_model" << YAML::Value << "pinhole";
    y << YAML::Key << "intrinsics" << YAML::Value;
    flow({c.fx, c.fy, c.cx, c.cy});
    y << YAML::Key << "distortion_model" << YAML::Value
      << (c.model == CameraModel::kRadTan ? "radtan" : c.model == CameraModel::kKB4 ? "equidistant" : "none");
    y << YAML::Key << "distortion_coeffs" << YAML::Value;
    flow({c.dist[0], c.dist[1], c.dist[2], c.dist[3]});
    y << YAML::Key << "resolution" << YAML::Value << YAML::Flow << YAML::BeginSeq << c.width << c.height << YAML::EndSeq;
    if (k.has_rectification) {
      y << YAML::Key << "rectification_matrix" << YAML::Value << YAML::BeginSeq;
      for (int r = 0; r < 3; ++r) flow({k.R_rect(r, 0), k.R_rect(r, 1), k.R_rect(r, 2)});
      y << YAML::EndSeq << YAML::Key << "projection_matrix" << YAML::Value << YAML::BeginSeq;
      for (int r = 0; r < 3; ++r) flow({k.P_rect(r, 0), k.P_rect(r, 1), k.P_rect(r, 2), k.P_rect(r, 3)});
      y << YAML::EndSeq;
    }
    y << YAML::EndMap;
  }
  y << YAML::EndMap;
  const std::string s = std::string(y.c_str()) + "\n";
  write_file_atomic(path, s.data(), s.size());
}

void rectify_forward_maps(const KalibrCamera& k, std::vector<float>* mx, std::vector<float>* my) {
  const Camera& c = k.camera;
  c.check();
  if (!k.has_rectification) fail("rectify", "the camera has no rectification_matrix / projection_matrix");
  const Eigen::Matrix3d M = k.P_rect.leftCols<3>() * k.R_rect;
  const size_t n = static_cast<size_t>(c.width) * static_cast<size_t>(c.height);
  mx->assign(n, NAN);
  my->assign(n, NAN);
  for (int y = 0; y < c.height; ++y)
    for (int x = 0; x < c.width; ++x) {
      Eigen::Vector2d xn;
      if (!c.undistort(Eigen::Vector2d(x, y), &xn)) continue;
      const Eigen::Vector3d h = M * Eigen::Vector3d(xn.x(), xn.y(), 1);
      if (!(h.z() > 0)) continue;
      const size_t i = static_cast<size_t>(y) * static_cast<size_t>(c.width) + static_cast<size_t>(x);
      (*mx)[i] = static_cast<float>(h.x() / h.z());
      (*my)[i] = static_cast<float>(h.y() / h.z());
    }
}

void rectify_inverse_maps(const KalibrCamera& k, int out_w, int out_h, cv::Mat* mx, cv::Mat* my) {
  const Camera& c = k.camera;
  c.check();
  if (!k.has_rectification) fail("rectify", "the camera has no rectification_matrix / projection_matrix");
  if (out_w <= 0 || out_h <= 0) fail("rectify", "invalid output size ", out_w, "x", out_h);
  cv::Mat K = (cv::Mat_<double>(3, 3) << c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1);
  cv::Mat D = (cv::Mat_<double>(1, 4) << 0, 0, 0, 0), R(3, 3, CV_64F), P(3, 4, CV_64F);
  if (c.model != CameraModel::kPinhole)
    for (int i = 0; i < 4; ++i) D.at<double>(0, i) = c.dist[static_cast<size_t>(i)];
  for (int r = 0; r < 3; ++r) {
    for (int q = 0; q < 3; ++q) R.at<double>(r, q) = k.R_rect(r, q);
    for (int q = 0; q < 4; ++q) P.at<double>(r, q) = k.P_rect(r, q);
  }
  if (c.model == CameraModel::kKB4)
    cv::fisheye::initUndistortRectifyMap(K, D, R, P, cv::Size(out_w, out_h), CV_32FC1, *mx, *my);
  else
    cv::initUndistortRectifyMap(K, D, R, P, cv::Size(out_w, out_h), CV_32FC1, *mx, *my);
}

std::vector<float> read_map_text(const std::string& path, int width, int height) {
  std::ifstream f(path);
  if (!f) fail("map", path, ": cannot open");
  std::vector<float> m;
  m.reserve(static_cast<size_t>(width) * static_cast<size_t>(height));
  std::string line;
  int row = 0;
  while (std::getline(f, line)) {
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    if (row == height) fail("map", path, ": more than the ", height, " rows expected");
    const char* s = line.c_str();
    int cols = 0;
    for (char* e = nullptr;; s = e) {
      while (*s == ' ' || *s == '\t' || *s == ',' || *s == '\r') ++s;
      if (!*s) break;
      const double v = std::strtod(s, &e);
      if (e == s) fail("map", path, ":", row + 1, ": '", std::string(s).substr(0, 20), "' is not a number");
      m.push_back(static_cast<float>(v));
      ++cols;
    }
    if (cols != width) fail("map", path, ":", row + 1, ": ", cols, " values, expected ", width);
    ++row;
  }
  if (row != height) fail("map", path, ": ", row, " rows, expected ", height);
  return m;
}

void write_map_text(const std::string& path, const std::vector<float>& m, int width, int height) {
  if (m.size() != static_cast<size_t>(width) * static_cast<size_t>(height))
    fail("map", path, ": ", m.size(), " values for ", width, "x", height);
  std::string s;
  s.reserve(m.size() * 12);
  char buf[32];
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) {
      std::snprintf(buf, sizeof buf, "%.9g%c", static_cast<double>(m[static_cast<size_t>(y) * width + x]),
                    x + 1 == width ? '\n' : ' ');
      s += buf;
    }
  write_file_atomic(path, s.data(), s.size());
}

}  // namespace evn::geometry
