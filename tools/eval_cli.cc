#include "tools/eval_cli.h"

#include <hdf5.h>

#include <cctype>
#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <algorithm>
#include <map>
#include <sstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "core/file_io.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "core/pth.h"
#include "events/pseudo_image.h"
#include "events/readers.h"
#include "events/voxel_grid.h"
#include "geometry/matching.h"
#include "geometry/metrics.h"
#include "geometry/pose.h"
#include "nn/inference.h"
#include "nn/keypoints.h"
#include "tools/model_cli.h"
#include "train/simulate.h"

namespace evn::tools {

namespace {

struct EvalArgs {
  std::string benchmark, image_weights, event_weights, baseline, out, data;
  int top_k = 1024, plots = 4, threads = 0, limit = 0, tasks_per_sequence = 100;
  int64_t window_us = 20'000, window_us_mvsec = 400'000;
  std::string sequences = "indoor_flying4,outdoor_day1", pairs_dir, write_tasks;
  int trim0 = 20, trim1 = 40;
};

// Body (IMU) pose at t by linear interpolation of position and slerp of rotation between the
// bracketing mocap samples.
template <class Time>
geometry::Pose interpolate(const std::vector<Time>& ts, const std::vector<geometry::Pose>& ps, Time t,
                           const std::string& file) {
  if (ts.empty() || t < ts.front() || t > ts.back())
    fail("eval", file, ": no mocap pose around t = ", t, " us (covers ", ts.empty() ? 0 : ts.front(), "..",
         ts.empty() ? 0 : ts.back(), ")");
  const size_t k = static_cast<size_t>(std::upper_bound(ts.begin(), ts.end(), t) - ts.begin());
  if (k >= ts.size()) return ps.back();
  const size_t j = k - 1;
  const double f = static_cast<double>(t - ts[j]) / static_cast<double>(ts[k] - ts[j]);
  geometry::Pose r;
  r.p = (1 - f) * ps[j].p + f * ps[k].p;
  r.q = ps[j].q.slerp(f, ps[k].q);
  return r;
}

// A whole float64 dataset (any rank), with its dims; missing: empty unless `required`.
std::vector<double> read_f64(const std::string& file, const std::string& ds, std::vector<hsize_t>* dims, bool required) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) fail("eval", file, ": cannot open");
  if (H5Lexists(f, ds.c_str(), H5P_DEFAULT) <= 0) {
    H5Fclose(f);
    if (required) fail("eval", file, ": no dataset ", ds);
    return {};
  }
  const hid_t d = H5Dopen2(f, ds.c_str(), H5P_DEFAULT);
  const hid_t sp = H5Dget_space(d);
  const int nd = H5Sget_simple_extent_ndims(sp);
  std::vector<hsize_t> dm(static_cast<size_t>(std::max(nd, 0)));
  H5Sget_simple_extent_dims(sp, dm.data(), nullptr);
  size_t n = 1;
  for (hsize_t x : dm) n *= x;
  std::vector<double> v(n);
  const herr_t r = n ? H5Dread(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) : 0;
  H5Sclose(sp), H5Dclose(d), H5Fclose(f);
  if (r < 0) fail("eval", file, ": reading ", ds, " failed");
  if (dims) *dims = dm;
  return v;
}

// MVSEC-RPE (METHOD B 4.1): pairs "idx0 idx1" index the depth-frame list restricted to the pose
// span and trimmed [trim0 : -trim1]; each depth frame takes the nearest image; poses are
// interpolated at the depth timestamps; events are the 400 ms ending at view 0's image; the
// relative pose is T_0to1 = pose1 inv(pose0); both cameras are cam0's pinhole K from the camchain
// yaml (the protocol's unrectified-K quirk, reproduced as is).
nlohmann::json mvsec_rpe_tasks(const std::string& root, const std::vector<std::string>& seqs, const std::string& pairs_dir,
                               int trim0, int trim1, int64_t window) {
  namespace fs = std::filesystem;
  nlohmann::json tasks = nlohmann::json::array();
  for (const std::string& s : seqs) {
    const std::string data = root + "/" + s + "_data.hdf5", gt = root + "/" + s + "_gt.hdf5";
    // Calibration: camchain-imucam-<scene>.yaml (scene = name without the trailing digits), else camchain-<seq>.yaml.
    std::string scene = s;
    while (!scene.empty() && std::isdigit(static_cast<unsigned char>(scene.back()))) scene.pop_back();
    std::string yaml;
    for (const std::string& c : {root + "/camchain-imucam-" + scene + ".yaml", root + "/camchain-" + s + ".yaml",
                                 root + "/" + s + "/camchain-" + s + ".yaml"})
      if (fs::exists(c)) yaml = c;
    if (yaml.empty()) fail("eval", root, ": no camchain-imucam-", scene, ".yaml (or camchain-", s, ".yaml) for ", s);
    double K[4] = {0, 0, 0, 0};
    {
      std::ifstream f(yaml);
      std::string line;
      bool cam0 = false, found = false;
      while (std::getline(f, line)) {
        if (line.rfind("cam0", 0) == 0) cam0 = true;
        else if (!line.empty() && line[0] != ' ' && line[0] != '\t') cam0 = false;
        const size_t k = line.find("intrinsics:");
        if (cam0 && k != std::string::npos) {
          std::string v = line.substr(k + 11);
          std::replace(v.begin(), v.end(), '[', ' ');
          std::replace(v.begin(), v.end(), ']', ' ');
          std::replace(v.begin(), v.end(), ',', ' ');
          std::istringstream ss(v);
          found = static_cast<bool>(ss >> K[0] >> K[1] >> K[2] >> K[3]);
          break;
        }
      }
      if (!found) fail("eval", yaml, ": no cam0 intrinsics [fx, fy, cx, cy]");
    }
    std::vector<hsize_t> pdims;
    const std::vector<double> img_ts = read_f64(data, "/davis/left/image_raw_ts", nullptr, true);
    std::vector<double> depth_ts = read_f64(gt, "/davis/left/depth_image_rect_ts", nullptr, false);
    if (depth_ts.empty()) depth_ts = read_f64(gt, "/davis/left/depth_image_raw_ts", nullptr, true);
    const std::vector<double> pose = read_f64(gt, "/davis/left/pose", &pdims, true),
                              pose_ts = read_f64(gt, "/davis/left/pose_ts", nullptr, true);
    if (pdims.size() != 3 || pdims[1] != 4 || pdims[2] != 4 || pdims[0] != pose_ts.size() || pose_ts.empty())
      fail("eval", gt, ": davis/left/pose must be [K,4,4] with K = len(pose_ts)");
    // (i) the depth frames inside the pose span, (ii) the trim.
    const auto [pmin, pmax] = std::minmax_element(pose_ts.begin(), pose_ts.end());
    const size_t lo = static_cast<size_t>(std::upper_bound(depth_ts.begin(), depth_ts.end(), *pmin) - depth_ts.begin());
    const size_t hi = static_cast<size_t>(std::lower_bound(depth_ts.begin(), depth_ts.end(), *pmax) - depth_ts.begin());
    std::vector<double> frames(depth_ts.begin() + static_cast<std::ptrdiff_t>(lo), depth_ts.begin() + static_cast<std::ptrdiff_t>(std::max(lo, hi)));
    if (static_cast<int>(frames.size()) <= trim0 + trim1)
      fail("eval", gt, ": ", frames.size(), " depth frames in the pose span, fewer than the trim ", trim0, " + ", trim1);
    frames = std::vector<double>(frames.begin() + trim0, frames.end() - trim1);
    std::vector<geometry::Pose> poses(pose_ts.size());  // T_cam_world
    for (size_t i = 0; i < poses.size(); ++i) {
      Eigen::Matrix3d R;
      for (size_t r = 0; r < 3; ++r) {
        for (size_t c = 0; c < 3; ++c) R(static_cast<int>(r), static_cast<int>(c)) = pose[16 * i + 4 * r + c];
        poses[i].p[static_cast<int>(r)] = pose[16 * i + 4 * r + 3];
      }
      poses[i].q = Eigen::Quaterniond(R).normalized();
    }
    auto pose_at = [&](double t) { return interpolate(pose_ts, poses, t, gt); };
    auto nearest_image = [&](double t) {
      size_t best = 0;
      for (size_t i = 1; i < img_ts.size(); ++i)
        if (std::abs(img_ts[i] - t) < std::abs(img_ts[best] - t)) best = i;
      return best;
    };
    const std::string pf = pairs_dir + "/" + s + "_final_indices.txt";
    std::ifstream pin(pf);
    if (!pin) fail("eval", pf, ": cannot open the pair list");
    geometry::Camera cam;
    // Image size from the frames dataset.
    {
      H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
      const hid_t f = H5Fopen(data.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
      const hid_t d = f >= 0 ? H5Dopen2(f, "/davis/left/image_raw", H5P_DEFAULT) : -1;
      if (d >= 0) {
        const hid_t sp = H5Dget_space(d);
        hsize_t dm[3] = {0, 0, 0};
        if (H5Sget_simple_extent_dims(sp, dm, nullptr) == 3) {
          cam.height = static_cast<int>(dm[1]);
          cam.width = static_cast<int>(dm[2]);
        }
        H5Sclose(sp);
        H5Dclose(d);
      }
      if (f >= 0) H5Fclose(f);
      if (d < 0) fail("eval", data, ": no davis/left/image_raw");
    }
    cam.fx = K[0], cam.fy = K[1], cam.cx = K[2], cam.cy = K[3];
    int line_no = 0;
    for (std::string line; std::getline(pin, line);) {
      ++line_no;
      std::istringstream ss(line);
      int64_t i0, i1;
      if (!(ss >> i0 >> i1)) continue;
      if (i0 < 0 || i1 < 0 || i0 >= static_cast<int64_t>(frames.size()) || i1 >= static_cast<int64_t>(frames.size()))
        fail("eval", pf, ":", line_no, ": pair (", i0, ", ", i1, ") outside the ", frames.size(), " trimmed depth frames");
      const double d0 = frames[static_cast<size_t>(i0)], d1 = frames[static_cast<size_t>(i1)];
      const size_t j0 = nearest_image(d0), j1 = nearest_image(d1);
      const geometry::Pose T = pose_at(d1) * pose_at(d0).inverse();  // T_0to1 = pose1 inv(pose0)
      const Eigen::Matrix3d R = T.R();
      const int64_t t0 = std::llround(img_ts[j0] * 1e6);
      tasks.push_back({{"id", tasks.size()}, {"sequence", s}, {"calibration", fs::path(yaml).filename().string()},
                       {"event_file", s + "_data.hdf5"}, {"t0_us", t0}, {"event_window_us", window},
                       {"frame_file", s + "_data.hdf5#davis/left/image_raw"}, {"frame_index", j1},
                       {"t1_us", std::llround(img_ts[j1] * 1e6)}, {"event_camera", train::camera_to_json(cam)},
                       {"frame_camera", train::camera_to_json(cam)},
                       {"R_frame_event", {R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2)}},
                       {"t_frame_event", {T.p.x(), T.p.y(), T.p.z()}}});
    }
  }
  if (tasks.empty()) fail("eval", root, ": the MVSEC-RPE pair lists gave no pairs");
  return {{"format", "evnexus-relative-pose-tasks"}, {"version", 1}, {"rig", "mvsec-rpe"}, {"tasks", tasks}};
}

// Tasks for a TUM-VIE-layout dataset (real or simulated): every sequence directory with
// *-events_left.h5, left_images/, image_timestamps_left.txt, mocap_data.txt and a calibration
// (calibration.txt naming camera-calibration{A,B}.json at the root, else the only json there).
// The frame camera is the calibration's first camera; the event camera the left event camera
// (index 2 of TUM-VIE's four, index 1 of our two). Each task pairs the event window ending at a
// frame's timestamp with that frame (the extrinsics plus the motion inside nothing: same instant).
nlohmann::json tumvie_tasks(const std::string& root, int per_sequence, int64_t window) {
  namespace fs = std::filesystem;
  nlohmann::json tasks = nlohmann::json::array();
  std::vector<fs::path> dirs;
  for (const auto& e : fs::directory_iterator(root))
    if (e.is_directory()) dirs.push_back(e.path());
  std::sort(dirs.begin(), dirs.end());
  for (const fs::path& d : dirs) {
    std::string events;
    for (const auto& e : fs::directory_iterator(d))
      if (e.path().filename().string().find("events_left.h5") != std::string::npos) events = e.path().filename().string();
    if (events.empty() || !fs::exists(d / "image_timestamps_left.txt") || !fs::exists(d / "mocap_data.txt")) continue;
    std::string calib;
    if (std::ifstream cf(d / "calibration.txt"); cf) std::getline(cf, calib);
    if (calib.empty())
      for (const auto& e : fs::directory_iterator(root))
        if (e.path().extension() == ".json" && e.path().filename().string().rfind("camera-calibration", 0) == 0)
          calib = e.path().filename().string();
    if (calib.empty()) fail("eval", d.string(), ": no calibration (calibration.txt or camera-calibration*.json)");
    const std::vector<train::RigCamera> cams = train::read_basalt_calibration(root + "/" + calib);
    if (cams.size() != 2 && cams.size() != 4)
      fail("eval", root, "/", calib, ": ", cams.size(), " cameras, expected 2 (frame, event) or 4 (TUM-VIE)");
    const train::RigCamera& fc = cams[0];
    const train::RigCamera& ec = cams[cams.size() == 4 ? 2 : 1];
    std::vector<int64_t> ft;
    {
      std::ifstream f(d / "image_timestamps_left.txt");
      for (std::string line; std::getline(f, line);)
        if (!line.empty() && line[0] != '#') ft.push_back(std::stoll(line));
    }
    std::vector<fs::path> images;
    for (const auto& e : fs::directory_iterator(d / "left_images")) images.push_back(e.path());
    std::sort(images.begin(), images.end());
    if (images.size() != ft.size())
      fail("eval", d.string(), ": ", images.size(), " images for ", ft.size(), " timestamps");
    std::vector<int64_t> mt;
    std::vector<geometry::Pose> mp;
    {
      std::ifstream f(d / "mocap_data.txt");
      for (std::string line; std::getline(f, line);) {
        if (line.empty() || line[0] == '#') continue;
        std::istringstream ss(line);
        int64_t t;
        double v[7];
        if (!(ss >> t >> v[0] >> v[1] >> v[2] >> v[3] >> v[4] >> v[5] >> v[6]))
          fail("eval", (d / "mocap_data.txt").string(), ": bad line '", line, "'");
        geometry::Pose p;
        p.p = Eigen::Vector3d(v[0], v[1], v[2]);
        p.q = Eigen::Quaterniond(v[6], v[3], v[4], v[5]).normalized();
        mt.push_back(t);
        mp.push_back(p);
      }
    }
    std::vector<size_t> ok;
    for (size_t k = 0; k < ft.size(); ++k)
      if (ft[k] >= window && ft[k] >= (mt.empty() ? 0 : mt.front()) && ft[k] <= (mt.empty() ? 0 : mt.back())) ok.push_back(k);
    const size_t n = std::min(ok.size(), static_cast<size_t>(std::max(0, per_sequence)));
    for (size_t q = 0; q < n; ++q) {
      const size_t k = ok[n > 1 ? q * (ok.size() - 1) / (n - 1) : ok.size() / 2];
      const geometry::Pose body = interpolate(mt, mp, ft[k], (d / "mocap_data.txt").string());
      const geometry::Pose T = (body * fc.T_body_cam).inverse() * (body * ec.T_body_cam);
      const Eigen::Matrix3d R = T.R();
      const std::string seq = d.filename().string();
      tasks.push_back({{"id", tasks.size()}, {"sequence", seq}, {"calibration", calib}, {"event_file", seq + "/" + events},
                       {"t0_us", ft[k]}, {"event_window_us", window},
                       {"frame_file", seq + "/left_images/" + images[k].filename().string()}, {"frame_index", k},
                       {"t1_us", ft[k]}, {"event_camera", train::camera_to_json(ec.camera)},
                       {"frame_camera", train::camera_to_json(fc.camera)},
                       {"R_frame_event", {R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2)}},
                       {"t_frame_event", {T.p.x(), T.p.y(), T.p.z()}}});
    }
  }
  if (tasks.empty()) fail("eval", root, ": no TUM-VIE sequence found (directories with *-events_left.h5, left_images/, ...)");
  return {{"format", "evnexus-relative-pose-tasks"}, {"version", 1}, {"rig", "tumvie"}, {"tasks", tasks}};
}

// A frame: a PNG/JPG path, or "file.hdf5#dataset" with an index into [M, H, W] uint8 (MVSEC).
cv::Mat load_frame(const std::string& root, const std::string& spec, int64_t index) {
  const size_t hash = spec.find('#');
  if (hash == std::string::npos) {
    cv::Mat g = cv::imread(root + "/" + spec, cv::IMREAD_GRAYSCALE);
    if (g.empty()) fail("eval", root + "/" + spec, ": cannot read the frame");
    return g;
  }
  const std::string file = root + "/" + spec.substr(0, hash), ds = spec.substr(hash + 1);
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) fail("eval", file, ": cannot open");
  const hid_t d = H5Dopen2(f, ds.c_str(), H5P_DEFAULT);
  if (d < 0) {
    H5Fclose(f);
    fail("eval", file, ": no dataset ", ds);
  }
  const hid_t sp = H5Dget_space(d);
  hsize_t dims[3] = {0, 0, 0};
  const int nd = H5Sget_simple_extent_dims(sp, dims, nullptr);
  if (nd != 3 || index < 0 || static_cast<hsize_t>(index) >= dims[0]) {
    H5Sclose(sp), H5Dclose(d), H5Fclose(f);
    fail("eval", file, ": ", ds, " has ", nd, " dims / ", dims[0], " frames; frame ", index, " wanted");
  }
  cv::Mat g(static_cast<int>(dims[1]), static_cast<int>(dims[2]), CV_8UC1);
  hsize_t start[3] = {static_cast<hsize_t>(index), 0, 0}, count[3] = {1, dims[1], dims[2]};
  H5Sselect_hyperslab(sp, H5S_SELECT_SET, start, nullptr, count, nullptr);
  const hid_t mem = H5Screate_simple(3, count, nullptr);
  const herr_t r = H5Dread(d, H5T_NATIVE_UINT8, mem, sp, H5P_DEFAULT, g.data);
  H5Sclose(mem), H5Sclose(sp), H5Dclose(d), H5Fclose(f);
  if (r < 0) fail("eval", file, ": reading frame ", index, " of ", ds, " failed");
  return g;
}

geometry::Points2 points_of(const Tensor& kp, const std::vector<int32_t>& idx) {
  geometry::Points2 p;
  for (int32_t i : idx) p.emplace_back(kp[2 * i], kp[2 * i + 1]);
  return p;
}

struct Result {
  int64_t id = 0;
  std::string sequence;
  int64_t kp0 = 0, kp1 = 0, matches = 0, inliers = 0;
  double err_R = NAN, err_t = NAN, err = NAN;
  bool success = false;
};

// The recall curve of pose errors up to 30 degrees, one polyline per group, as a PNG.
void plot_curves(const std::string& path, const std::map<std::string, std::vector<double>>& groups) {
  const int W = 640, H = 420, L = 60, B = 50, T = 20, R = 160;
  cv::Mat c(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  auto px = [&](double e, double r) {
    return cv::Point(L + static_cast<int>(e / 30.0 * (W - L - R)), H - B - static_cast<int>(r * (H - B - T)));
  };
  cv::rectangle(c, px(0, 0), px(30, 1), cv::Scalar(0, 0, 0), 1);
  for (int e = 0; e <= 30; e += 5) {
    cv::line(c, px(e, 0), px(e, 1), cv::Scalar(225, 225, 225), 1);
    cv::putText(c, std::to_string(e), px(e, 0) + cv::Point(-8, 18), cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(0, 0, 0));
  }
  for (int r = 0; r <= 10; r += 2)
    cv::putText(c, std::to_string(r * 10) + "%", px(0, r / 10.0) + cv::Point(-45, 4), cv::FONT_HERSHEY_SIMPLEX, 0.4,
                cv::Scalar(0, 0, 0));
  cv::putText(c, "pose error (deg)", cv::Point(W / 2 - 80, H - 12), cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0));
  const cv::Scalar colours[] = {{200, 80, 0}, {0, 140, 0}, {0, 0, 200}, {160, 0, 160}, {0, 140, 160}, {90, 90, 90}};
  int k = 0;
  for (const auto& [name, errs] : groups) {
    const cv::Scalar col = colours[k % 6];
    std::vector<double> e;
    for (double v : errs) e.push_back(std::isfinite(v) ? v : 1e9);
    std::sort(e.begin(), e.end());
    std::vector<cv::Point> pts = {px(0, 0)};
    for (size_t i = 0; i < e.size() && e[i] <= 30; ++i) {
      pts.push_back(px(e[i], static_cast<double>(i) / e.size()));
      pts.push_back(px(e[i], static_cast<double>(i + 1) / e.size()));
    }
    const double last = pts.empty() ? 0 : (H - B - pts.back().y) / static_cast<double>(H - B - T);
    pts.push_back(px(30, last));
    cv::polylines(c, pts, false, col, name == "pooled" ? 2 : 1, cv::LINE_AA);
    cv::putText(c, name, cv::Point(W - R + 10, T + 18 * (k + 1)), cv::FONT_HERSHEY_SIMPLEX, 0.45, col);
    ++k;
  }
  std::vector<uint8_t> buf;
  cv::imencode(".png", c, buf);
  write_file_atomic(path, buf.data(), buf.size());
}

int run_eval(const EvalArgs& a) {
  set_num_threads(a.threads);
  const bool tumvie = a.benchmark == "tumvie", mvsec = a.benchmark == "mvsec-rpe";
  if ((tumvie || mvsec) && a.data.empty()) fail("eval", "--benchmark ", a.benchmark, " needs --data DIR (the dataset root)");
  const std::string root = tumvie || mvsec ? a.data : a.benchmark;
  nlohmann::json tj;
  if (tumvie) {
    tj = tumvie_tasks(root, a.tasks_per_sequence, a.window_us);
  } else if (mvsec) {
    std::vector<std::string> seqs;
    std::stringstream ss(a.sequences);
    for (std::string x; std::getline(ss, x, ',');)
      if (!x.empty()) seqs.push_back(x);
    std::string pairs = a.pairs_dir;
    if (pairs.empty()) {
      const char* sh = std::getenv("EVN_SHARED_DIR");
      pairs = std::string(sh ? sh : "../shared") + "/data/mvsec_rpe";
    }
    tj = mvsec_rpe_tasks(root, seqs, pairs, a.trim0, a.trim1, a.window_us_mvsec);
  } else {
    std::ifstream tf(root + "/tasks.json");
    if (!tf) fail("eval", root, ": no tasks.json (write one with evnexus simulate, or use --benchmark tumvie --data DIR)");
    try {
      tj = nlohmann::json::parse(tf);
    } catch (const std::exception& e) {
      fail("eval", root, "/tasks.json: ", e.what());
    }
  }
  if (tj.value("format", "") != "evnexus-relative-pose-tasks") fail("eval", root, "/tasks.json: not an EvNexus task list");
  if (!a.write_tasks.empty()) {
    const std::string js = tj.dump(1) + "\n";
    write_file_atomic(a.write_tasks, js.data(), js.size());
  }
  const bool pseudo = a.baseline == "pseudo-image";
  if (!a.baseline.empty() && !pseudo) fail("eval", "unknown --baseline '", a.baseline, "' (pseudo-image)");
  if (!pseudo && a.event_weights.empty()) fail("eval", "--event-weights is required (or --baseline pseudo-image)");
  // The fast inference path (fused, sparse for events): the same features as the training path.
  auto sp_net = load_superpoint_weights(a.image_weights);
  auto sp = std::make_unique<nn::FastSuperPoint>(*sp_net);
  std::unique_ptr<nn::EventBranch> eb_net = pseudo ? nullptr : load_event_branch_weights(a.event_weights);
  std::unique_ptr<nn::FastEventBranch> eb = pseudo ? nullptr : std::make_unique<nn::FastEventBranch>(*eb_net);
  nn::KeypointOptions ko;
  ko.top_k = a.top_k;
  const auto& tasks = tj.at("tasks");
  const size_t n = a.limit > 0 ? std::min<size_t>(tasks.size(), static_cast<size_t>(a.limit)) : tasks.size();
  std::vector<Result> res(n);
  if (!a.out.empty()) std::filesystem::create_directories(a.out + "/plots");
  Progress bar("eval", static_cast<int64_t>(n), "pairs");
  for (size_t k = 0; k < n; ++k) {
    const auto& t = tasks[k];
    Result& r = res[k];
    r.id = t.at("id").get<int64_t>();
    r.sequence = t.at("sequence").get<std::string>();
    const geometry::Camera ce = train::camera_from_json(t.at("event_camera"), "task " + std::to_string(r.id));
    const geometry::Camera cf = train::camera_from_json(t.at("frame_camera"), "task " + std::to_string(r.id));
    const int64_t t0 = t.at("t0_us").get<int64_t>(), win = t.at("event_window_us").get<int64_t>();
    events::EventStream ev = events::read_event_file(root + "/" + t.at("event_file").get<std::string>(), t0 - win, t0);
    ev.width = ce.width;
    ev.height = ce.height;
    nn::Features fe;
    if (pseudo) {  // SuperPoint on the latest-polarity image, grey = 0.299 R + 0.587 G + 0.114 B (kornia)
      const std::vector<uint8_t> bgr = events::latest_polarity_bgr(ev);
      Tensor g({ce.height, ce.width});
      for (int64_t i = 0; i < g.numel(); ++i)
        g[i] = (0.114f * bgr[3 * i] + 0.587f * bgr[3 * i + 1] + 0.299f * bgr[3 * i + 2]) / 255.f;
      fe = nn::extract_superpoint(*sp, g, ko);
    } else {
      events::VoxelGridOptions vo;
      vo.bins = static_cast<int>(eb->in_channels()) - 1;
      fe = nn::extract_events(*eb, events::voxel_grid(ev, vo), ko);
    }
    const cv::Mat frame = load_frame(root, t.at("frame_file").get<std::string>(), t.at("frame_index").get<int64_t>());
    const nn::Features ff = nn::extract_superpoint(*sp, gray_tensor(frame), ko);
    r.kp0 = fe.kp.keypoints.shape()[0];
    r.kp1 = ff.kp.keypoints.shape()[0];
    const geometry::Matches m = geometry::match_mnn(fe.kp.descriptors, ff.kp.descriptors);
    r.matches = static_cast<int64_t>(m.size());
    Eigen::Matrix3d Rg;
    for (int i = 0; i < 9; ++i) Rg(i / 3, i % 3) = t.at("R_frame_event").at(static_cast<size_t>(i)).get<double>();
    const Eigen::Vector3d tg(t.at("t_frame_event")[0].get<double>(), t.at("t_frame_event")[1].get<double>(),
                             t.at("t_frame_event")[2].get<double>());
    const geometry::Points2 p0 = points_of(fe.kp.keypoints, m.idx0), p1 = points_of(ff.kp.keypoints, m.idx1);
    const geometry::RelativePose pose = geometry::estimate_relative_pose(p0, p1, ce, cf);
    if (pose.success) {
      r.success = true;
      r.inliers = pose.num_inliers;
      r.err_R = geometry::rotation_error_deg(pose.R, Rg);
      r.err_t = geometry::translation_error_deg(pose.t, tg);
      r.err = geometry::pose_error_deg(pose.R, pose.t, Rg, tg);
    }
    if (!a.out.empty() && static_cast<int>(k) < a.plots) {
      const std::vector<uint8_t> bgr = events::latest_polarity_bgr(ev);
      const cv::Mat left(ev.height, ev.width, CV_8UC3, const_cast<uint8_t*>(bgr.data()));
      cv::Mat right;
      cv::cvtColor(frame, right, cv::COLOR_GRAY2BGR);
      cv::Mat canvas(std::max(left.rows, right.rows), left.cols + right.cols, CV_8UC3, cv::Scalar(0, 0, 0));
      left.copyTo(canvas(cv::Rect(0, 0, left.cols, left.rows)));
      right.copyTo(canvas(cv::Rect(left.cols, 0, right.cols, right.rows)));
      for (size_t q = 0; q < m.size(); ++q) {
        const bool inl = pose.success && q < pose.inlier_mask.size() && pose.inlier_mask[q];
        const cv::Scalar col = inl ? cv::Scalar(0, 220, 0) : cv::Scalar(0, 0, 220);
        const cv::Point A(static_cast<int>(p0[q].x()), static_cast<int>(p0[q].y()));
        const cv::Point Bp(static_cast<int>(p1[q].x()) + left.cols, static_cast<int>(p1[q].y()));
        cv::line(canvas, A, Bp, col, 1, cv::LINE_AA);
      }
      char txt[160];
      std::snprintf(txt, sizeof txt, "task %lld  matches %lld  inliers %lld  error %.2f deg", static_cast<long long>(r.id),
                    static_cast<long long>(r.matches), static_cast<long long>(r.inliers), r.err);
      cv::putText(canvas, txt, cv::Point(8, 18), cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
      std::vector<uint8_t> buf;
      cv::imencode(".png", canvas, buf);
      char fn[64];
      std::snprintf(fn, sizeof fn, "/plots/task%05lld.png", static_cast<long long>(r.id));
      write_file_atomic(a.out + fn, buf.data(), buf.size());
    }
    bar.update(static_cast<int64_t>(k + 1), r.sequence);
  }
  bar.finish();
  // Summaries per sequence and pooled, AUC in both conventions.
  std::map<std::string, std::vector<double>> groups;
  for (const Result& r : res) {
    groups[r.sequence].push_back(r.err);
    groups["pooled"].push_back(r.err);
  }
  const std::vector<double> th = {5, 10, 20};
  nlohmann::ordered_json summary;
  summary["protocol"] = {
      {"matcher", "mutual nearest neighbour (no ratio, no threshold)"},
      {"keypoints", "top " + std::to_string(a.top_k) + ", NMS radius 4, border 4"},
      {"pose", "OpenCV findEssentialMat on undistorted normalised points, RANSAC 1.0 px / mean focal, 0.999; recoverPose on every 3x3 block, most inliers"},
      {"error", "max(rotation angle, translation angle folded at 90 deg)"},
      {"auc", "trapezoid up to 5/10/20 deg; ei-nexus drops failures, superglue counts them as never recalled"},
      {"event_input", pseudo ? "SuperPoint on the latest-polarity pseudo-image (baseline)" : "event branch on the 16-bin voxel grid + mask"},
      {"image_weights", a.image_weights}, {"event_weights", pseudo ? "" : a.event_weights}, {"benchmark", root}};
  std::printf("%-18s %6s %8s %8s %7s | %6s %6s %6s | %6s %6s %6s\n", "sequence", "pairs", "matches", "inl.rat", "fail",
              "AUC5", "AUC10", "AUC20", "sg@5", "sg@10", "sg@20");
  for (const auto& [name, errs] : groups) {
    double matches = 0, inl = 0;
    int64_t fails = 0, cnt = 0;
    for (const Result& r : res)
      if (name == "pooled" || r.sequence == name) {
        ++cnt;
        matches += static_cast<double>(r.matches);
        if (r.matches > 0) inl += static_cast<double>(r.inliers) / static_cast<double>(r.matches);
        fails += !std::isfinite(r.err);
      }
    const auto ei = geometry::pose_auc(errs, th, true), sg = geometry::pose_auc(errs, th, false);
    std::printf("%-18s %6lld %8.1f %8.3f %7lld | %6.2f %6.2f %6.2f | %6.2f %6.2f %6.2f\n", name.c_str(),
                static_cast<long long>(cnt), matches / cnt, inl / cnt, static_cast<long long>(fails), 100 * ei[0],
                100 * ei[1], 100 * ei[2], 100 * sg[0], 100 * sg[1], 100 * sg[2]);
    summary["groups"][name] = {{"pairs", cnt}, {"mean_matches", matches / cnt}, {"mean_inlier_ratio", inl / cnt},
                               {"failures", fails}, {"auc_einexus", ei}, {"auc_superglue", sg}};
  }
  if (!a.out.empty()) {
    std::string csv = "id,sequence,keypoints_event,keypoints_frame,matches,inliers,success,err_R_deg,err_t_deg,err_deg\n";
    char line[256];
    for (const Result& r : res) {
      std::snprintf(line, sizeof line, "%lld,%s,%lld,%lld,%lld,%lld,%d,%.6g,%.6g,%.6g\n", static_cast<long long>(r.id),
                    r.sequence.c_str(), static_cast<long long>(r.kp0), static_cast<long long>(r.kp1),
                    static_cast<long long>(r.matches), static_cast<long long>(r.inliers), r.success ? 1 : 0, r.err_R,
                    r.err_t, r.err);
      csv += line;
    }
    write_file_atomic(a.out + "/results.csv", csv.data(), csv.size());
    const std::string js = summary.dump(2) + "\n";
    write_file_atomic(a.out + "/summary.json", js.data(), js.size());
    plot_curves(a.out + "/pose_error_curves.png", groups);
    std::printf("wrote %s/{results.csv, summary.json, pose_error_curves.png, plots/}\n", a.out.c_str());
  }
  return 0;
}

}  // namespace

void add_eval_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<EvalArgs>();
  auto* c = app.add_subcommand("eval", "Relative-pose evaluation (AUC@5/10/20, both conventions) of event-to-image "
                                       "matching on a task list (evnexus simulate writes one)");
  c->add_option("--benchmark", a->benchmark, "a dataset directory holding tasks.json, or 'tumvie' (with --data)")->required();
  c->add_option("--data", a->data, "tumvie: the dataset root (sequence directories, camera-calibration*.json)")
      ->check(CLI::ExistingDirectory);
  c->add_option("--tasks-per-sequence", a->tasks_per_sequence, "tumvie: frames evaluated per sequence, evenly spread")
      ->capture_default_str();
  c->add_option("--window-us", a->window_us, "tumvie: event window before each frame (METHOD A3: 20 ms)")->capture_default_str();
  c->add_option("--sequences", a->sequences, "mvsec-rpe: comma-separated sequences (<seq>_data.hdf5, <seq>_gt.hdf5 in --data)")
      ->capture_default_str();
  c->add_option("--pairs-dir", a->pairs_dir, "mvsec-rpe: directory of <seq>_final_indices.txt (default $EVN_SHARED_DIR or "
                                             "../shared, data/mvsec_rpe)");
  c->add_option("--trim-start", a->trim0, "mvsec-rpe: depth frames dropped at the start (MVSECDataset: 20)")->capture_default_str();
  c->add_option("--trim-end", a->trim1, "mvsec-rpe: depth frames dropped at the end (MVSECDataset: 40)")->capture_default_str();
  c->add_option("--write-tasks", a->write_tasks, "also write the task list evaluated (built for tumvie / mvsec-rpe) as JSON");
  c->add_option("--mvsec-window-us", a->window_us_mvsec, "mvsec-rpe: event window before view 0's image")->capture_default_str();
  c->add_option("--image-weights", a->image_weights, "SuperPoint weights (.pth or .safetensors)")->required()
      ->check(CLI::ExistingFile);
  c->add_option("--event-weights", a->event_weights, "event-branch weights (.safetensors)")->check(CLI::ExistingFile);
  c->add_option("--baseline", a->baseline, "pseudo-image: SuperPoint on the latest-polarity image instead of the event branch");
  c->add_option("--top-k", a->top_k, "keypoints per view")->capture_default_str();
  c->add_option("--plots", a->plots, "match plots for the first N pairs")->capture_default_str();
  c->add_option("--limit", a->limit, "evaluate only the first N tasks (0: all)");
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_option("--out", a->out, "directory for results.csv, summary.json, pose_error_curves.png and plots/");
  c->callback([a, &rc] { rc = run_eval(*a); });
}

}  // namespace evn::tools
