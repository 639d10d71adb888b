#pragma once
// The benchmarks `evnexus eval` runs, as relative-pose task lists (format
// "evnexus-relative-pose-tasks", the one `evnexus simulate` writes), and the data they point at.
// A task: event window [t0_us - event_window_us, t0_us) of event_file seen by event_camera (with
// "event_window_end_inclusive": true, [t0_us - event_window_us, t0_us]: MVSEC-RPE, as EI-Nexus
// slices it), the frame frame_file[#dataset] / frame_index seen by frame_camera, ground truth
// R_frame_event, t_frame_event (x_frame = R x_event + t).
#include <array>
#include <cstdint>
#include <map>
#include <utility>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "events/event_stream.h"
#include "geometry/rectify.h"
#include "train/pose_tasks.h"

namespace evn::tools {

using train::event_window;  // the task helpers live in train/pose_tasks.h (the trainer validates on tasks too)
using train::frame_dims;
using train::load_frame;

// MVSEC-RPE (METHOD B 4.1) from <root>/<seq>_data.hdf5, <seq>_gt.hdf5, the camchain yaml and the
// pair lists <pairs_dir>/<seq>_final_indices.txt. Ground truth as EI-Nexus' PoseInterpolator: the
// stored davis/left/pose P is camera to world (T_world_cam); P is interpolated at the two depth
// timestamps (translation linearly, rotation by slerp) and inverted, so T_0to1 = pose1 inv(pose0)
// = inv(P1) P0. Events: [image_ts - window, image_ts], the end included.
// rectify: "auto" (rectify when cam0 has a rectification), "on" (required), "off".
nlohmann::json mvsec_rpe_tasks(const std::string& root, const std::vector<std::string>& seqs, const std::string& pairs_dir,
                               int trim0, int trim1, int64_t window, const std::string& rectify = "auto");

// TUM-VIE layout (real or simulated): `per_sequence` frames per sequence, evenly spread; the event
// window ending at frame k against frame k + frame_step; calibration: a camera-calibration*.json
// at the root ("" = calibration.txt beside the events, else the only one).
nlohmann::json tumvie_tasks(const std::string& root, int per_sequence, int64_t window, int frame_step = 0,
                            const std::string& calibration = "");

// The rectification a task may ask for (MVSEC, as EI-Nexus' MVSEC_rectify.py): "event_rectify"
// {"x_map", "y_map" (text maps) | "calibration", "camera" (maps built from the camchain); "border"}
// sends raw events through the forward maps; "frame_rectify" {"calibration", "camera"} remaps the
// frame (bilinear, black outside). Paths relative to root; maps are built once per file. Not
// thread-safe (eval calls it from its serial read stage).
class Rectifier {
 public:
  explicit Rectifier(std::string root) : root_(std::move(root)) {}
  // false, and `out` untouched, when the task has no event_rectify.
  bool events(const nlohmann::json& task, const events::EventStream& raw, events::WarpedEvents* out);
  bool frame(const nlohmann::json& task, const cv::Mat& raw, cv::Mat* out);

 private:
  struct Maps {
    std::vector<float> x, y;
  };
  std::string root_;
  std::map<std::string, Maps> event_maps_;
  std::map<std::string, std::pair<cv::Mat, cv::Mat>> frame_maps_;
};

// Camera `cam` of a Kalibr camchain, which must be width x height (the size of the `what` it rectifies).
geometry::KalibrCamera read_camera_for(const std::string& yaml, const std::string& cam, int width, int height,
                                       const char* what);


}  // namespace evn::tools
