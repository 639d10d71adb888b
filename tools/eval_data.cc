#include "tools/eval_data.h"

#include "events/h5_api.h"  // HDF5, loaded on first use

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "events/hdf5_events.h"
#include "events/warp.h"
#include "geometry/rectify.h"
#include "geometry/trajectory.h"
#include "train/simulate.h"

namespace evn::tools {

namespace {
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



}  // namespace


// MVSEC-RPE (METHOD B 4.1): pairs "idx0 idx1" index the depth-frame list restricted to the pose
// span and trimmed [trim0 : -trim1]; each depth frame takes the nearest image; the stored poses
// (camera to world, EI-Nexus' PoseInterpolator) are interpolated at the depth timestamps and
// inverted; events are the 400 ms ending at view 0's image, its timestamp included; the relative
// pose is T_0to1 = pose1 inv(pose0) = inv(P1) P0; both cameras are cam0's pinhole K from the camchain
// yaml (the protocol's unrectified-K quirk, reproduced as is). Rectified like EI-Nexus'
// MVSEC_rectify.py unless rectify is "off": from its <seq>_rectified.h5 when present (event_file
// "...#davis/left/events_rect", sub-pixel), else the tasks carry event_rectify / frame_rectify.
nlohmann::json mvsec_rpe_tasks(const std::string& root, const std::vector<std::string>& seqs, const std::string& pairs_dir,
                               int trim0, int trim1, int64_t window, const std::string& rectify) {
  if (rectify != "auto" && rectify != "on" && rectify != "off")
    fail("eval", "--rectify '", rectify, "': expected auto, on or off");
  namespace fs = std::filesystem;
  nlohmann::json tasks = nlohmann::json::array();
  for (const std::string& s : seqs) {
    const std::string data = root + "/" + s + "_data.hdf5", gt = root + "/" + s + "_gt.hdf5";
    // Calibration: camchain-imucam-<scene>.yaml (scene = name without the trailing digits), else
    // camchain-<seq>.yaml, in DIR or in <scene>_calib/ or <scene>/ below it (where MVSEC's
    // calibration zips unpack); the rectification maps <scene>_left_{x,y}_map.txt beside it.
    std::string scene = s;
    while (!scene.empty() && std::isdigit(static_cast<unsigned char>(scene.back()))) scene.pop_back();
    auto find = [&](const std::vector<std::string>& names) -> std::string {
      for (const std::string& d : {std::string(), scene + "_calib/", scene + "/", s + "/"})
        for (const std::string& n : names)
          if (fs::exists(root + "/" + d + n)) return d + n;
      return "";
    };
    const std::string yaml = find({"camchain-imucam-" + scene + ".yaml", "camchain-" + s + ".yaml"});
    if (yaml.empty()) fail("eval", root, ": no camchain-imucam-", scene, ".yaml (or camchain-", s, ".yaml) for ", s);
    const geometry::KalibrCamera kal = geometry::read_kalibr_camera(root + "/" + yaml, "cam0");
    const double K[4] = {kal.camera.fx, kal.camera.fy, kal.camera.cx, kal.camera.cy};
    nlohmann::json event_rect, frame_rect;
    // EI-Nexus' own rectified file, when there, is what its evaluation read: events and frames from it.
    const std::string rect_file = rectify == "off" ? "" : find({s + "_rectified.h5"});
    const std::string event_file = rect_file.empty() ? s + "_data.hdf5" : rect_file + "#davis/left/events_rect",
                      frame_file = rect_file.empty() ? s + "_data.hdf5#davis/left/image_raw" : rect_file + "#davis/left/image_rect";
    if (rectify != "off" && rect_file.empty()) {
      if (!kal.has_rectification) {
        if (rectify == "on") fail("eval", root, "/", yaml, ": --rectify on, but cam0 has no rectification_matrix / projection_matrix");
        std::fprintf(stderr, "eval: %s has no rectification for cam0: %s evaluated on raw events and images\n", yaml.c_str(), s.c_str());
      } else {
        frame_rect = {{"calibration", yaml}, {"camera", "cam0"}};
        const std::string mx = find({scene + "_left_x_map.txt", s + "_left_x_map.txt"}),
                          my = find({scene + "_left_y_map.txt", s + "_left_y_map.txt"});
        if (!mx.empty() && !my.empty())
          event_rect = {{"x_map", mx}, {"y_map", my}, {"border", 1}};
        else
          event_rect = {{"calibration", yaml}, {"camera", "cam0"}, {"border", 1}};
      }
    }
    std::vector<uint64_t> pdims;
    const std::vector<double> img_ts = events::read_hdf5_f64(data, "/davis/left/image_raw_ts", nullptr, true);
    std::vector<double> depth_ts = events::read_hdf5_f64(gt, "/davis/left/depth_image_rect_ts", nullptr, false);
    if (depth_ts.empty()) depth_ts = events::read_hdf5_f64(gt, "/davis/left/depth_image_raw_ts", nullptr, true);
    const std::vector<double> pose = events::read_hdf5_f64(gt, "/davis/left/pose", &pdims, true),
                              pose_ts = events::read_hdf5_f64(gt, "/davis/left/pose_ts", nullptr, true);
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
    std::vector<geometry::Pose> poses(pose_ts.size());  // as stored: T_world_cam (camera to world)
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
    geometry::Camera cam;  // the image size from the frames dataset
    const std::array<int64_t, 3> dims = frame_dims(data, "/davis/left/image_raw");
    cam.height = static_cast<int>(dims[1]);
    cam.width = static_cast<int>(dims[2]);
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
      // PoseInterpolator returns inv(P(t)): T_0to1 = inv(P(d1)) inv(inv(P(d0))) = inv(P(d1)) P(d0).
      const geometry::Pose T = pose_at(d1).inverse() * pose_at(d0);
      const Eigen::Matrix3d R = T.R();
      const int64_t t0 = std::llround(img_ts[j0] * 1e6);
      tasks.push_back({{"id", tasks.size()}, {"sequence", s}, {"calibration", fs::path(yaml).filename().string()},
                       {"event_file", event_file}, {"t0_us", t0}, {"event_window_us", window},
                       {"event_window_end_inclusive", true},
                       {"frame_file", frame_file}, {"frame_index", j1},
                       {"t1_us", std::llround(img_ts[j1] * 1e6)}, {"event_camera", train::camera_to_json(cam)},
                       {"frame_camera", train::camera_to_json(cam)},
                       {"R_frame_event", {R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2)}},
                       {"t_frame_event", {T.p.x(), T.p.y(), T.p.z()}}});
      if (!event_rect.is_null()) {
        tasks.back()["event_rectify"] = event_rect;
        tasks.back()["frame_rectify"] = frame_rect;
      }
    }
  }
  if (tasks.empty()) fail("eval", root, ": the MVSEC-RPE pair lists gave no pairs");
  return {{"format", "evnexus-relative-pose-tasks"}, {"version", 1}, {"rig", "mvsec-rpe"}, {"tasks", tasks}};
}

// Tasks for a TUM-VIE-layout dataset (real or simulated). A sequence is a `<name>-events_left.h5`
// in the root or in a directory below it; its frames (left_images/, image_timestamps_left.txt) and
// mocap_data.txt sit beside it or in a `<name>-vi_gt_data/` directory (how TUM-VIE's archives
// unpack). Its calibration: calibration.txt beside the events naming camera-calibration{A,B}.json
// at the root, --calibration, or the only camera-calibration*.json there. The frame camera is the
// calibration's first camera; the event camera the left event camera (index 2 of TUM-VIE's four,
// index 1 of our two). Task k pairs the event window ending at frame k's timestamp with frame
// k + frame_step (0: the same instant, ground truth = the extrinsics); body poses come from the
// mocap (T_world_body) interpolated at both times.
nlohmann::json tumvie_tasks(const std::string& root, int per_sequence, int64_t window, int frame_step,
                            const std::string& calibration) {
  namespace fs = std::filesystem;
  if (frame_step < 0) fail("eval", "--frame-step ", frame_step, " must be >= 0");
  const std::string suffix = "-events_left.h5";
  auto ends_with = [](const std::string& s, const std::string& x) {
    return s.size() >= x.size() && s.compare(s.size() - x.size(), x.size(), x) == 0;
  };
  std::vector<fs::path> event_files;
  for (const auto& e : fs::directory_iterator(root)) {
    if (e.is_regular_file() && ends_with(e.path().filename().string(), suffix)) event_files.push_back(e.path());
    if (e.is_directory())
      for (const auto& f : fs::directory_iterator(e.path()))
        if (f.is_regular_file() && ends_with(f.path().filename().string(), suffix)) event_files.push_back(f.path());
  }
  std::sort(event_files.begin(), event_files.end());
  std::vector<std::string> calibs;
  for (const auto& e : fs::directory_iterator(root))
    if (e.path().extension() == ".json" && e.path().filename().string().rfind("camera-calibration", 0) == 0)
      calibs.push_back(e.path().filename().string());
  std::sort(calibs.begin(), calibs.end());
  nlohmann::json tasks = nlohmann::json::array();
  for (const fs::path& ef : event_files) {
    const fs::path d = ef.parent_path();
    const std::string file = ef.filename().string(), seq = file.substr(0, file.size() - suffix.size());
    fs::path g;  // frames and mocap
    for (const fs::path& c : {d, d / (seq + "-vi_gt_data"), fs::path(root) / (seq + "-vi_gt_data")})
      if (fs::exists(c / "image_timestamps_left.txt") && fs::exists(c / "mocap_data.txt") && fs::is_directory(c / "left_images")) {
        g = c;
        break;
      }
    if (g.empty()) {
      std::fprintf(stderr, "eval: %s: no left_images/, image_timestamps_left.txt, mocap_data.txt beside it or in %s-vi_gt_data/; skipped\n",
                   ef.string().c_str(), seq.c_str());
      continue;
    }
    std::string calib = calibration;
    if (calib.empty())
      if (std::ifstream cf(d / "calibration.txt"); cf) std::getline(cf, calib);
    if (calib.empty()) {
      if (calibs.size() != 1)
        fail("eval", ef.string(), ": ", calibs.size(), " camera-calibration*.json in ", root,
             calibs.empty() ? "" : " (" + calibs.front() + ", ...)",
             "; name one with --calibration or a calibration.txt beside the events");
      calib = calibs.front();
    }
    const std::vector<train::RigCamera> cams = train::read_basalt_calibration(root + "/" + calib);
    if (cams.size() != 2 && cams.size() != 4)
      fail("eval", root, "/", calib, ": ", cams.size(), " cameras, expected 2 (frame, event) or 4 (TUM-VIE)");
    const train::RigCamera& fc = cams[0];
    const train::RigCamera& ec = cams[cams.size() == 4 ? 2 : 1];
    std::vector<int64_t> ft;
    {
      std::ifstream f(g / "image_timestamps_left.txt");
      int line_no = 0;
      for (std::string line; std::getline(f, line);) {
        ++line_no;
        if (line.empty() || line[0] == '#') continue;
        try {
          ft.push_back(std::stoll(line));
        } catch (const std::exception&) {
          fail("eval", (g / "image_timestamps_left.txt").string(), ":", line_no, ": '", line, "' is not a timestamp (us)");
        }
      }
    }
    std::vector<fs::path> images;
    for (const auto& e : fs::directory_iterator(g / "left_images")) images.push_back(e.path());
    std::sort(images.begin(), images.end());
    if (images.size() != ft.size())
      fail("eval", g.string(), ": ", images.size(), " images in left_images/ for ", ft.size(), " timestamps");
    std::vector<int64_t> mt;
    std::vector<geometry::Pose> mp;
    {
      std::ifstream f(g / "mocap_data.txt");
      for (std::string line; std::getline(f, line);) {
        if (line.empty() || line[0] == '#') continue;
        std::istringstream ss(line);
        int64_t t;
        double v[7];
        if (!(ss >> t >> v[0] >> v[1] >> v[2] >> v[3] >> v[4] >> v[5] >> v[6]))
          fail("eval", (g / "mocap_data.txt").string(), ": bad line '", line, "' (expected t_us tx ty tz qx qy qz qw)");
        geometry::Pose p;
        p.p = Eigen::Vector3d(v[0], v[1], v[2]);
        p.q = Eigen::Quaterniond(v[6], v[3], v[4], v[5]).normalized();
        mt.push_back(t);
        mp.push_back(p);
      }
    }
    auto covered = [&](int64_t t) { return !mt.empty() && t >= mt.front() && t <= mt.back(); };
    std::vector<size_t> ok;
    for (size_t k = 0; k + static_cast<size_t>(frame_step) < ft.size(); ++k)
      if (ft[k] >= window && covered(ft[k]) && covered(ft[k + static_cast<size_t>(frame_step)])) ok.push_back(k);
    const size_t n = std::min(ok.size(), static_cast<size_t>(std::max(0, per_sequence)));
    const std::string mocap = (g / "mocap_data.txt").string();
    const std::string rel_events = fs::relative(ef, root).generic_string(), rel_g = fs::relative(g, root).generic_string();
    const std::string name = d == fs::path(root) || fs::relative(d, root) == "." ? seq : fs::relative(d, root).generic_string();
    for (size_t q = 0; q < n; ++q) {
      const size_t k = ok[n > 1 ? q * (ok.size() - 1) / (n - 1) : ok.size() / 2], k1 = k + static_cast<size_t>(frame_step);
      const geometry::Pose b0 = interpolate(mt, mp, ft[k], mocap), b1 = interpolate(mt, mp, ft[k1], mocap);
      const geometry::Pose T = (b1 * fc.T_body_cam).inverse() * (b0 * ec.T_body_cam);
      const Eigen::Matrix3d R = T.R();
      tasks.push_back({{"id", tasks.size()}, {"sequence", name}, {"calibration", calib}, {"event_file", rel_events},
                       {"t0_us", ft[k]}, {"event_window_us", window},
                       {"frame_file", rel_g + "/left_images/" + images[k1].filename().string()}, {"frame_index", k1},
                       {"t1_us", ft[k1]}, {"event_camera", train::camera_to_json(ec.camera)},
                       {"frame_camera", train::camera_to_json(fc.camera)},
                       {"R_frame_event", {R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2)}},
                       {"t_frame_event", {T.p.x(), T.p.y(), T.p.z()}}});
    }
  }
  if (tasks.empty())
    fail("eval", root, ": no TUM-VIE sequence with usable frames found (<name>-events_left.h5 with left_images/, "
                       "image_timestamps_left.txt and mocap_data.txt beside it or in <name>-vi_gt_data/)");
  return {{"format", "evnexus-relative-pose-tasks"}, {"version", 1}, {"rig", "tumvie"}, {"tasks", tasks}};
}


geometry::KalibrCamera read_camera_for(const std::string& yaml, const std::string& cam, int width, int height,
                                       const char* what) {
  const geometry::KalibrCamera k = geometry::read_kalibr_camera(yaml, cam);
  if (k.camera.width != width || k.camera.height != height)
    fail("eval", yaml, ": resolution ", k.camera.width, "x", k.camera.height, " but the ", what, " are ", width, "x", height);
  return k;
}


bool Rectifier::events(const nlohmann::json& task, const events::EventStream& raw, events::WarpedEvents* out) {
  if (!task.contains("event_rectify")) return false;
  const nlohmann::json& r = task.at("event_rectify");
  const std::string key = r.dump();
  auto it = event_maps_.find(key);
  if (it == event_maps_.end()) {
    Maps m;
    if (r.contains("x_map")) {
      m.x = geometry::read_map_text(root_ + "/" + r.at("x_map").get<std::string>(), raw.width, raw.height);
      m.y = geometry::read_map_text(root_ + "/" + r.at("y_map").get<std::string>(), raw.width, raw.height);
    } else {
      const geometry::KalibrCamera k = read_camera_for(root_ + "/" + r.at("calibration").get<std::string>(),
                                                       r.value("camera", "cam0"), raw.width, raw.height, "events");
      geometry::rectify_forward_maps(k, &m.x, &m.y);
    }
    it = event_maps_.emplace(key, std::move(m)).first;
  }
  *out = events::remap_events(raw, it->second.x, it->second.y, raw.width, raw.height, nullptr, r.value("border", 1.0));
  return true;
}

bool Rectifier::frame(const nlohmann::json& task, const cv::Mat& raw, cv::Mat* out) {
  if (!task.contains("frame_rectify")) return false;
  const nlohmann::json& r = task.at("frame_rectify");
  const std::string key = r.dump() + "@" + std::to_string(raw.cols) + "x" + std::to_string(raw.rows);
  auto it = frame_maps_.find(key);
  if (it == frame_maps_.end()) {
    const geometry::KalibrCamera k = read_camera_for(root_ + "/" + r.at("calibration").get<std::string>(),
                                                     r.value("camera", "cam0"), raw.cols, raw.rows, "frames");
    std::pair<cv::Mat, cv::Mat> m;
    geometry::rectify_inverse_maps(k, raw.cols, raw.rows, &m.first, &m.second);
    it = frame_maps_.emplace(key, std::move(m)).first;
  }
  cv::remap(raw, *out, it->second.first, it->second.second, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  return true;
}

}  // namespace evn::tools
