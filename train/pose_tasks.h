#pragma once
// Relative-pose tasks (format "evnexus-relative-pose-tasks", the one `evnexus simulate` writes and
// `evnexus eval` reads) and the one pose measurement both `eval` and the trainers' validation use:
// MNN matches between the event view's and the frame view's features, the essential matrix (B 4.1),
// and the error against the task's ground truth R_frame_event, t_frame_event (x_frame = R x_event + t).
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <utility>
#include <vector>

#include "events/event_stream.h"
#include "geometry/camera.h"
#include "geometry/matching.h"
#include "geometry/pose.h"
#include "events/voxel_grid.h"
#include "nn/event_branch.h"
#include "nn/keypoints.h"
#include "nn/superpoint.h"

namespace evn::train {

// The task's event window as a half-open [t_begin, t_end) in microseconds (an inclusive end is
// t0_us + 1: timestamps are integer microseconds).
std::pair<int64_t, int64_t> event_window(const nlohmann::json& task);

// {M, H, W} of an [M, H, W] uint8 HDF5 frame dataset, naming the file and dataset when it is not one.
std::array<int64_t, 3> frame_dims(const std::string& file, const std::string& dataset);

// A frame: a PNG/JPG path relative to root (or absolute, or root ""), or "file.hdf5#dataset" with an
// index into [M, H, W] uint8.
cv::Mat load_frame(const std::string& root, const std::string& spec, int64_t index);
// An 8-bit grey frame as the networks' input: [H, W] = pixel / 255.
Tensor grey_tensor(const cv::Mat& grey);

// The task's R_frame_event and t_frame_event.
void task_ground_truth(const nlohmann::json& task, Eigen::Matrix3d* R, Eigen::Vector3d* t);

struct PoseOutcome {
  int64_t kp0 = 0, kp1 = 0, matches = 0, inliers = 0;
  double err_R = NAN, err_t = NAN, err = NAN;  // degrees; NaN when the pose failed
  bool success = false;
  geometry::Matches m;
  geometry::Points2 p0, p1;      // the matched keypoints, event view then frame view
  geometry::RelativePose pose;
};
PoseOutcome pose_outcome(const nn::Features& event_view, const nn::Features& frame_view, const geometry::Camera& ce,
                         const geometry::Camera& cf, const Eigen::Matrix3d& R, const Eigen::Vector3d& t);

// AUC@5/10/20 in both conventions of a list of pose errors (NaN = failure).
struct PoseAuc {
  std::array<double, 3> einexus{}, superglue{};  // failures dropped / counted as never recalled
  int64_t tasks = 0, failures = 0;
};
PoseAuc pose_auc_of(const std::vector<double>& errors);

// A task with its data loaded: events of the window on the event camera, the grey frame.
struct LoadedTask {
  nlohmann::json task;
  events::EventStream events;
  cv::Mat frame;
  geometry::Camera event_camera, frame_camera;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
};
// Up to `limit` tasks (0: all) of a task list, spread evenly over the list, with their data. Tasks
// that need rectification (MVSEC's event_rectify / frame_rectify, sub-pixel event files) are refused
// naming the task: `evnexus eval` evaluates those.
std::vector<LoadedTask> load_plain_tasks(const std::string& tasks_json, int limit);

// The trainers' validation: relative-pose AUC of an event branch on held-out tasks. The tasks and the
// teacher's frame features are loaded on the first run and kept (the teacher is frozen).
class PoseValidator {
 public:
  PoseValidator(std::string tasks_json, int limit, int top_k, events::VoxelGridOptions voxel);
  // auc20 (EI-Nexus convention, the figure best.safetensors follows), auc5, auc10, the SuperGlue
  // convention's three, and the mean matches per task.
  static std::vector<std::string> names() { return {"auc20", "auc5", "auc10", "auc5_sg", "auc10_sg", "auc20_sg", "matches"}; }
  // net runs in eval mode at its own precision (the caller restores train mode). Under mpirun every
  // rank must call it: the tasks are dealt round the ranks and the figures gathered on all.
  std::vector<double> run(nn::EventBranch& net, nn::SuperPoint& teacher, Precision teacher_precision);

 private:
  std::string tasks_json_;
  int limit_, top_k_;
  events::VoxelGridOptions voxel_;
  std::vector<LoadedTask> tasks_;
  std::vector<nn::Features> frames_;
};

}  // namespace evn::train
