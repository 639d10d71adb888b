#pragma once
// The simulator's datasets: rigs (a DAVIS-like aligned camera; a TUM-VIE-like decoupled frame +
// event camera pair with calibrations A and B), sequences rendered from photograph-textured rooms
// along smooth trajectories, events by ESIM, frames with exposure, gamma and noise, written in the
// real on-disk layouts (MVSEC HDF5; TUM-VIE events h5 + images + Basalt-style calibration + mocap)
// plus a relative-pose task list. Same seed and options: same bytes.
// Poses: T_a_b maps b-frame points to frame a (X_a = R X_b + t); t in microseconds, metres.
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "events/esim.h"
#include "geometry/camera.h"
#include "geometry/scene.h"
#include "geometry/trajectory.h"
#include "train/photos.h"

namespace evn::train {

enum class RigKind { kDavis, kTumVie };
RigKind rig_from_name(const std::string& name);  // "davis", "tumvie"
const char* rig_name(RigKind r);

struct RigCamera {
  geometry::Camera camera;
  geometry::Pose T_body_cam;  // the camera in the rig body frame
};

struct Rig {
  RigKind kind = RigKind::kDavis;
  RigCamera frame;                     // the frame camera
  std::vector<RigCamera> event;        // per calibration: DAVIS one (the frame camera itself), TUM-VIE A and B
  std::vector<std::string> calibration_names;
  double frame_rate_hz = 25;
  // DAVIS346: 346x260, radtan, events and frames share the sensor.
  static Rig davis();
  // TUM-VIE: frames 1024x1024 and events 1280x720, both KB4, scaled by the factors (defaults
  // 0.5: 512x512 and 640x360); calibration A and B differ in the event camera's extrinsics.
  static Rig tumvie(double frame_scale = 0.5, double event_scale = 0.5);
};

struct SimulateOptions {
  RigKind rig = RigKind::kDavis;
  int sequences = 1;
  double seconds = 2;
  uint64_t seed = 0;
  // Photo names for resolve_photos (train/photos.h): registry ids, "training", "validation", "all",
  // opencv-doc file names or image paths. Empty: "training", every kind of the training split.
  std::vector<std::string> textures;
  geometry::MotionProfile profile = geometry::MotionProfile::kHandheld;
  double frame_scale = 0.5, event_scale = 0.5;  // TUM-VIE only
  double frame_rate_hz = 0;                     // 0: the rig's (DAVIS 25, TUM-VIE 20)
  double exposure_ms = 8;
  int blur_subframes = 3;                       // renders averaged over the exposure (1: no blur)
  double read_noise = 1.5;                      // Gaussian noise on uint8 frames, in grey levels
  int frame_supersample = 2, event_supersample = 1;
  bool depth = true;                            // DAVIS: depth maps in the gt file
  // Also render a grey frame from the event camera at each task's t0 (<seq>/oracle/<id>.png, the
  // task's oracle_frame_file): the upper bound `evnexus eval --baseline oracle-frame` measures.
  bool oracle_frames = false;
  int tasks_per_group = 10;                     // relative-pose tasks per (sequence, calibration)
  int task_offset_frames = 2;                   // frame index t1 - t0 drawn from [0, this] ([1, this] for DAVIS)
  int64_t event_window_us = 0;                  // 0: DAVIS 100 ms, TUM-VIE 20 ms (METHOD A3)
  geometry::RoomOptions room;
  events::EsimOptions esim;
  bool progress = true;
  void check() const;
};

struct SequenceReport {
  std::string name, calibration;
  int64_t events = 0;
  int frames = 0;
  double event_seconds = 0, frame_seconds = 0;  // wall time spent on each
  events::EsimStats esim;
};

struct SimulateReport {
  std::vector<SequenceReport> sequences;
  int tasks = 0;
  double wall_seconds = 0;
};

SimulateReport simulate_dataset(const SimulateOptions& o, const std::string& out_dir);

// Basalt-style calibration json (TUM-VIE's camera-calibration{A,B}.json and ours): value0.T_imu_cam
// [{px, py, pz, qx, qy, qz, qw}], value0.intrinsics [{camera_type kb4 | pinhole | radtan8 ...,
// intrinsics {fx, fy, cx, cy, k1 ...}}], value0.resolution [[w, h]]. Read defensively: a missing or
// mistyped key throws naming the file and the key.
std::vector<RigCamera> read_basalt_calibration(const std::string& path);

// The ground-truth relative pose of a task: frame camera at t1 from event camera at t0.
geometry::Pose relative_pose(const geometry::Trajectory& body, const RigCamera& event, int64_t t0_us,
                             const RigCamera& frame, int64_t t1_us);

// Cameras in task lists and dataset.json: {model, width, height, fx, fy, cx, cy, dist[4]}.
nlohmann::ordered_json camera_to_json(const geometry::Camera& c);
geometry::Camera camera_from_json(const nlohmann::json& j, const std::string& where);  // throws naming `where`

// Encodes linear intensity to an 8-bit frame: gamma 1 / 2.2, Gaussian noise (sigma in grey levels,
// seeded), rounding and clamping.
void encode_frame(const float* linear, size_t n, double noise_sigma, uint64_t seed, uint8_t* out);

}  // namespace evn::train
