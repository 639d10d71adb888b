#include "train/pose_tasks.h"

#include "events/h5_api.h"  // HDF5, loaded on first use

#include <cmath>
#include <filesystem>

#include "core/dist.h"
#include "core/error.h"
#include "events/readers.h"
#include "geometry/image_mat.h"
#include "geometry/metrics.h"
#include "train/config.h"
#include "train/simulate.h"
#include "nn/inference.h"

namespace evn::train {

namespace {
// root/path, or path itself when absolute or root is empty.
std::string join(const std::string& root, const std::string& path) {
  return root.empty() || (!path.empty() && path[0] == '/') ? path : root + "/" + path;
}
}  // namespace

std::pair<int64_t, int64_t> event_window(const nlohmann::json& t) {
  const int64_t t0 = t.at("t0_us").get<int64_t>(), win = t.at("event_window_us").get<int64_t>();
  const bool inclusive = t.contains("event_window_end_inclusive") && t.at("event_window_end_inclusive").get<bool>();
  return {t0 - win, inclusive ? t0 + 1 : t0};
}

std::array<int64_t, 3> frame_dims(const std::string& file, const std::string& ds) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) fail("tasks", file, ": cannot open");
  const hid_t d = H5Dopen2(f, ds.c_str(), H5P_DEFAULT);
  hsize_t dims[3] = {0, 0, 0};
  int nd = -1;
  if (d >= 0) {
    const hid_t sp = H5Dget_space(d);
    nd = H5Sget_simple_extent_dims(sp, dims, nullptr);
    H5Sclose(sp);
    H5Dclose(d);
  }
  H5Fclose(f);
  if (d < 0) fail("tasks", file, ": no dataset ", ds);
  if (nd != 3) fail("tasks", file, ": ", ds, " has ", nd, " dimensions, expected [M, H, W]");
  return {static_cast<int64_t>(dims[0]), static_cast<int64_t>(dims[1]), static_cast<int64_t>(dims[2])};
}

// A frame: a PNG/JPG path, or "file.hdf5#dataset" with an index into [M, H, W] uint8 (MVSEC).
cv::Mat load_frame(const std::string& root, const std::string& spec, int64_t index) {
  const size_t hash = spec.find('#');
  if (hash == std::string::npos) {
    const std::string file = join(root, spec);
    return geometry::read_image_mat(file, ImageRead::kGray);
  }
  const std::string file = join(root, spec.substr(0, hash)), ds = spec.substr(hash + 1);
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) fail("tasks", file, ": cannot open");
  const hid_t d = H5Dopen2(f, ds.c_str(), H5P_DEFAULT);
  if (d < 0) {
    H5Fclose(f);
    fail("tasks", file, ": no dataset ", ds);
  }
  const hid_t sp = H5Dget_space(d);
  hsize_t dims[3] = {0, 0, 0};
  const int nd = H5Sget_simple_extent_dims(sp, dims, nullptr);
  if (nd != 3 || index < 0 || static_cast<hsize_t>(index) >= dims[0]) {
    H5Sclose(sp), H5Dclose(d), H5Fclose(f);
    fail("tasks", file, ": ", ds, " has ", nd, " dims / ", dims[0], " frames; frame ", index, " wanted");
  }
  cv::Mat g(static_cast<int>(dims[1]), static_cast<int>(dims[2]), CV_8UC1);
  hsize_t start[3] = {static_cast<hsize_t>(index), 0, 0}, count[3] = {1, dims[1], dims[2]};
  H5Sselect_hyperslab(sp, H5S_SELECT_SET, start, nullptr, count, nullptr);
  const hid_t mem = H5Screate_simple(3, count, nullptr);
  const herr_t r = H5Dread(d, H5T_NATIVE_UINT8, mem, sp, H5P_DEFAULT, g.data);
  H5Sclose(mem), H5Sclose(sp), H5Dclose(d), H5Fclose(f);
  if (r < 0) fail("tasks", file, ": reading frame ", index, " of ", ds, " failed");
  return g;
}

void task_ground_truth(const nlohmann::json& t, Eigen::Matrix3d* R, Eigen::Vector3d* tr) {
  const nlohmann::json& r = t.at("R_frame_event");
  const nlohmann::json& v = t.at("t_frame_event");
  if (!r.is_array() || r.size() != 9 || !v.is_array() || v.size() != 3)
    fail("tasks", "task ", t.value("id", -1), ": R_frame_event must hold 9 numbers and t_frame_event 3");
  for (int i = 0; i < 9; ++i) (*R)(i / 3, i % 3) = r.at(static_cast<size_t>(i)).get<double>();
  for (int i = 0; i < 3; ++i) (*tr)(i) = v.at(static_cast<size_t>(i)).get<double>();
}

PoseOutcome pose_outcome(const nn::Features& fe, const nn::Features& ff, const geometry::Camera& ce,
                         const geometry::Camera& cf, const Eigen::Matrix3d& R, const Eigen::Vector3d& t) {
  PoseOutcome r;
  r.kp0 = fe.kp.keypoints.shape()[0];
  r.kp1 = ff.kp.keypoints.shape()[0];
  r.m = geometry::match_mnn(fe.kp.descriptors, ff.kp.descriptors);
  r.matches = static_cast<int64_t>(r.m.size());
  for (int32_t i : r.m.idx0) r.p0.emplace_back(fe.kp.keypoints[2 * i], fe.kp.keypoints[2 * i + 1]);
  for (int32_t i : r.m.idx1) r.p1.emplace_back(ff.kp.keypoints[2 * i], ff.kp.keypoints[2 * i + 1]);
  r.pose = geometry::estimate_relative_pose(r.p0, r.p1, ce, cf);
  if (r.pose.success) {
    r.success = true;
    r.inliers = r.pose.num_inliers;
    r.err_R = geometry::rotation_error_deg(r.pose.R, R);
    r.err_t = geometry::translation_error_deg(r.pose.t, t);
    r.err = geometry::pose_error_deg(r.pose.R, r.pose.t, R, t);
  }
  return r;
}

PoseAuc pose_auc_of(const std::vector<double>& errors) {
  PoseAuc a;
  a.tasks = static_cast<int64_t>(errors.size());
  std::vector<double> e;
  for (double v : errors) {
    a.failures += std::isfinite(v) ? 0 : 1;
    e.push_back(std::isfinite(v) ? v : INFINITY);
  }
  const std::vector<double> th = {5, 10, 20};
  const std::vector<double> ei = geometry::pose_auc(e, th, true), sg = geometry::pose_auc(e, th, false);
  for (size_t k = 0; k < 3; ++k) a.einexus[k] = ei[k], a.superglue[k] = sg[k];
  return a;
}

std::vector<LoadedTask> load_plain_tasks(const std::string& path, int limit) {
  const nlohmann::json list = read_json_file(path);
  if (!list.contains("tasks") || !list.at("tasks").is_array() || list.at("tasks").empty())
    fail("tasks", path, ": no 'tasks' array (expected an evnexus-relative-pose-tasks list, e.g. evnexus simulate's tasks.json)");
  const std::string root = std::filesystem::path(path).parent_path().string();
  const nlohmann::json& all = list.at("tasks");
  const size_t n = all.size(), take = limit > 0 ? std::min(n, static_cast<size_t>(limit)) : n;
  std::vector<LoadedTask> out;
  for (size_t k = 0; k < take; ++k) {
    const nlohmann::json& t = all.at(k * n / take);
    const std::string where = path + " task " + t.value("id", nlohmann::json(-1)).dump();
    if (t.contains("event_rectify") || t.contains("frame_rectify") ||
        t.at("event_file").get<std::string>().find('#') != std::string::npos)
      fail("tasks", where, ": needs rectification; evaluate this list with evnexus eval");
    LoadedTask L;
    L.task = t;
    L.event_camera = camera_from_json(t.at("event_camera"), where);
    L.frame_camera = camera_from_json(t.at("frame_camera"), where);
    const auto [tb, te] = event_window(t);
    L.events = events::read_event_file(join(root, t.at("event_file").get<std::string>()), tb, te);
    L.events.width = L.event_camera.width;
    L.events.height = L.event_camera.height;
    L.frame = load_frame(root, t.at("frame_file").get<std::string>(), t.at("frame_index").get<int64_t>());
    if (L.frame.cols != L.frame_camera.width || L.frame.rows != L.frame_camera.height)
      fail("tasks", where, ": the frame is ", L.frame.cols, "x", L.frame.rows, " but frame_camera says ",
           L.frame_camera.width, "x", L.frame_camera.height);
    task_ground_truth(t, &L.R, &L.t);
    out.push_back(std::move(L));
  }
  return out;
}

Tensor grey_tensor(const cv::Mat& g) {
  if (g.empty() || g.type() != CV_8UC1) fail("grey_tensor", "expected an 8-bit grey frame, got type ", g.type(), " of ", g.cols, "x", g.rows);
  Tensor t({g.rows, g.cols});
  for (int y = 0; y < g.rows; ++y)
    for (int x = 0; x < g.cols; ++x) t[static_cast<int64_t>(y) * g.cols + x] = g.at<uint8_t>(y, x) / 255.f;
  return t;
}

PoseValidator::PoseValidator(std::string tasks_json, int limit, int top_k, events::VoxelGridOptions voxel)
    : tasks_json_(std::move(tasks_json)), limit_(limit), top_k_(top_k), voxel_(voxel) {
  if (tasks_json_.empty())
    fail("config", "'validation.tasks' must name a held-out task list (evnexus simulate's tasks.json)");
  if (!std::filesystem::is_regular_file(tasks_json_))  // now, not at the first validation hours later
    fail("config", "'validation.tasks' = '", tasks_json_, "': no such file (a held-out task list, evnexus simulate's tasks.json)");
  if (limit_ < 0) fail("config", "'validation.limit' = ", limit_, " must be >= 0 (0: every task)");
  voxel_.check();
}

std::vector<double> PoseValidator::run(nn::EventBranch& net, nn::SuperPoint& teacher, Precision teacher_precision) {
  // Under mpirun every rank calls this: task k runs on rank k mod R, and one all-reduce gathers the
  // per-task results into their slots (x + 0 is exact), so every rank ends with one process's figures.
  const size_t R = static_cast<size_t>(dist::size()), me = static_cast<size_t>(dist::rank());
  nn::KeypointOptions ko;
  ko.top_k = top_k_;
  if (tasks_.empty()) {
    tasks_ = load_plain_tasks(tasks_json_, limit_);
    nn::FastSuperPoint sp(teacher, teacher_precision);
    frames_.resize(tasks_.size());
    for (size_t k = me; k < tasks_.size(); k += R) frames_[k] = nn::extract_superpoint(sp, grey_tensor(tasks_[k].frame), ko);
  }
  net.eval();
  nn::FastEventBranch eb(net, net.precision());
  const size_t n = tasks_.size();
  std::vector<double> slots(2 * n + 1, 0.0);  // per task: error, success; then the matches' sum
  for (size_t k = me; k < n; k += R) {
    const LoadedTask& t = tasks_[k];
    const nn::Features fe = nn::extract_events(eb, events::voxel_grid(t.events, voxel_), ko);
    const PoseOutcome r = pose_outcome(fe, frames_[k], t.event_camera, t.frame_camera, t.R, t.t);
    slots[2 * k] = r.success ? r.err : 0.0;
    slots[2 * k + 1] = r.success ? 1.0 : 0.0;
    slots[2 * n] += static_cast<double>(r.matches);
  }
  if (R > 1) dist::allreduce_sum(slots.data(), slots.size());
  std::vector<double> errs(n);
  for (size_t k = 0; k < n; ++k) errs[k] = slots[2 * k + 1] > 0 ? slots[2 * k] : NAN;
  const PoseAuc a = pose_auc_of(errs);
  return {a.einexus[2], a.einexus[0], a.einexus[1], a.superglue[0], a.superglue[1], a.superglue[2],
          slots[2 * n] / static_cast<double>(std::max<size_t>(n, 1))};
}

}  // namespace evn::train
