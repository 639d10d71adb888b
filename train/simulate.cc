#include "train/simulate.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/dist.h"
#include "core/error.h"
#include "core/file_io.h"
#include "core/image_io.h"
#include "core/progress.h"
#include "core/rng.h"
#include "events/hdf5_events.h"
#include "events/pseudo_image.h"
#include "events/readers.h"
#include "geometry/rectify.h"

namespace evn::train {

namespace fs = std::filesystem;
using geometry::Camera;
using geometry::CameraModel;
using geometry::Pose;

RigKind rig_from_name(const std::string& n) {
  if (n == "davis") return RigKind::kDavis;
  if (n == "tumvie") return RigKind::kTumVie;
  fail("simulate", "unknown rig '", n, "' (expected davis or tumvie)");
}

const char* rig_name(RigKind r) { return r == RigKind::kDavis ? "davis" : "tumvie"; }

namespace {

Pose make_pose(double rx, double ry, double rz, Eigen::Vector3d t) {  // small rotations, radians
  Pose p;
  p.q = Eigen::Quaterniond(Eigen::AngleAxisd(rz, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(ry, Eigen::Vector3d::UnitY()) *
                           Eigen::AngleAxisd(rx, Eigen::Vector3d::UnitX()));
  p.p = t;
  return p;
}

}  // namespace

Rig Rig::davis() {
  Rig r;
  r.kind = RigKind::kDavis;
  Camera c;  // DAVIS346 with a 4 mm lens (MVSEC-like intrinsics)
  c.model = CameraModel::kRadTan;
  c.width = 346;
  c.height = 260;
  c.fx = 226.4;
  c.fy = 226.2;
  c.cx = 173.6;
  c.cy = 133.7;
  c.dist = {-0.048, 0.011, 0.0002, -0.0004};
  r.frame = {c, Pose()};
  r.event = {r.frame};
  r.calibration_names = {"A"};
  r.frame_rate_hz = 25;
  return r;
}

Rig Rig::tumvie(double frame_scale, double event_scale) {
  if (!(frame_scale > 0 && frame_scale <= 1 && event_scale > 0 && event_scale <= 1))
    fail("simulate", "TUM-VIE scales ", frame_scale, ", ", event_scale, " outside (0, 1]");
  Rig r;
  r.kind = RigKind::kTumVie;
  Camera f;  // 1024x1024 frame camera, Kannala-Brandt (TUM-VIE-like values)
  f.model = CameraModel::kKB4;
  f.width = f.height = 1024;
  f.fx = 747.3;
  f.fy = 747.1;
  f.cx = 490.8;
  f.cy = 511.4;
  f.dist = {0.019, 0.0020, 0.0011, -0.0005};
  Camera e;  // 1280x720 event camera
  e.model = CameraModel::kKB4;
  e.width = 1280;
  e.height = 720;
  e.fx = 1046.0;
  e.fy = 1045.6;
  e.cx = 641.2;
  e.cy = 358.5;
  e.dist = {-0.047, 0.021, -0.027, 0.011};
  const auto scaled = [](const Camera& c, double s) {
    Camera o = c.scaled(s, s);
    o.width = static_cast<int>(std::lround(c.width * s));
    o.height = static_cast<int>(std::lround(c.height * s));
    return o;
  };
  // Body = IMU. The frame camera sits 2 cm off it; the event camera ~7 cm beside the frame camera,
  // remounted between the two calibration sessions (A, B).
  r.frame = {scaled(f, frame_scale), make_pose(0.004, -0.006, 0.002, {0.02, -0.005, 0.01})};
  r.event = {{scaled(e, event_scale), make_pose(0.010, 0.021, -0.006, {0.091, -0.004, 0.012})},
             {scaled(e, event_scale), make_pose(-0.008, 0.035, 0.009, {0.088, 0.006, 0.004})}};
  r.calibration_names = {"A", "B"};
  r.frame_rate_hz = 20;
  return r;
}

void SimulateOptions::check() const {
  if (sequences < 1 || !(seconds > 0) || seconds > 3600 || exposure_ms < 0 || blur_subframes < 1 || read_noise < 0 ||
      frame_supersample < 1 || event_supersample < 1 || tasks_per_group < 0 || task_offset_frames < 0 ||
      event_window_us < 0 || frame_rate_hz < 0)
    fail("simulate", "invalid options: sequences ", sequences, ", seconds ", seconds, ", exposure ", exposure_ms,
         " ms, blur subframes ", blur_subframes, ", tasks ", tasks_per_group, ", window ", event_window_us, " us");
  room.check();
  esim.check();
}

Pose relative_pose(const geometry::Trajectory& body, const RigCamera& event, int64_t t0, const RigCamera& frame,
                   int64_t t1) {
  const Pose w_ev = body.at(static_cast<double>(t0) * 1e-6) * event.T_body_cam;
  const Pose w_fr = body.at(static_cast<double>(t1) * 1e-6) * frame.T_body_cam;
  return w_fr.inverse() * w_ev;  // X_frame(t1) = T X_event(t0)
}

nlohmann::ordered_json camera_to_json(const Camera& c) {
  nlohmann::ordered_json j;
  j["model"] = geometry::camera_model_name(c.model);
  j["width"] = c.width;
  j["height"] = c.height;
  j["fx"] = c.fx;
  j["fy"] = c.fy;
  j["cx"] = c.cx;
  j["cy"] = c.cy;
  j["dist"] = c.dist;
  return j;
}

Camera camera_from_json(const nlohmann::json& j, const std::string& where) {
  Camera c;
  const std::string m = j.at("model").get<std::string>();
  if (m == "kb4") c.model = CameraModel::kKB4;
  else if (m == "radtan") c.model = CameraModel::kRadTan;
  else if (m == "pinhole") c.model = CameraModel::kPinhole;
  else fail("camera", where, ": unknown camera model '", m, "'");
  c.width = j.at("width").get<int>();
  c.height = j.at("height").get<int>();
  c.fx = j.at("fx").get<double>();
  c.fy = j.at("fy").get<double>();
  c.cx = j.at("cx").get<double>();
  c.cy = j.at("cy").get<double>();
  for (size_t k = 0; k < 4; ++k) c.dist[k] = j.at("dist").at(k).get<double>();
  c.check();
  return c;
}

void encode_frame(const float* lin, size_t n, double sigma, uint64_t seed, uint8_t* out) {
  Rng rng(seed);
  for (size_t i = 0; i < n; ++i) {
    double v = 255.0 * std::pow(std::clamp(static_cast<double>(lin[i]), 0.0, 1.0), 1 / 2.2);
    if (sigma > 0) v += sigma * rng.normal();
    out[i] = static_cast<uint8_t>(std::clamp(std::lround(v), 0L, 255L));
  }
}

namespace {

nlohmann::ordered_json pose_json(const Pose& p) {  // Basalt's {px, py, pz, qx, qy, qz, qw}
  return {{"px", p.p.x()}, {"py", p.p.y()}, {"pz", p.p.z()}, {"qx", p.q.x()}, {"qy", p.q.y()}, {"qz", p.q.z()}, {"qw", p.q.w()}};
}

// Basalt-style calibration (TUM-VIE's camera-calibration{A,B}.json): cameras [frame, event].
std::string basalt_calibration(const Rig& rig, size_t calib) {
  nlohmann::ordered_json v;
  const RigCamera* cams[2] = {&rig.frame, &rig.event[calib]};
  for (const RigCamera* c : cams) {
    v["T_imu_cam"].push_back(pose_json(c->T_body_cam));
    nlohmann::ordered_json in;
    in["camera_type"] = "kb4";
    in["intrinsics"] = {{"fx", c->camera.fx}, {"fy", c->camera.fy}, {"cx", c->camera.cx}, {"cy", c->camera.cy},
                        {"k1", c->camera.dist[0]}, {"k2", c->camera.dist[1]}, {"k3", c->camera.dist[2]},
                        {"k4", c->camera.dist[3]}};
    v["intrinsics"].push_back(in);
    v["resolution"].push_back({c->camera.width, c->camera.height});
  }
  v["evnexus_cameras"] = {"frame_left", "event_left"};  // which entry is which (our addition)
  nlohmann::ordered_json j;
  j["value0"] = v;
  return j.dump(4) + "\n";
}

// MVSEC's calibration for the DAVIS rig: a Kalibr camchain whose rectification keeps K (R = I,
// P = [K | 0], so the protocol's unrectified K stays right), and the forward x/y maps MVSEC ships.
void write_mvsec_calibration(const std::string& dir, const std::string& seq, const Camera& c) {
  geometry::KalibrCamera k;
  k.camera = c;
  k.has_rectification = true;
  k.P_rect.leftCols<3>() = c.K();
  geometry::write_kalibr_camchain(dir + "/camchain-" + seq + ".yaml", {k});
  std::vector<float> mx, my;
  geometry::rectify_forward_maps(k, &mx, &my);
  geometry::write_map_text(dir + "/" + seq + "_left_x_map.txt", mx, c.width, c.height);
  geometry::write_map_text(dir + "/" + seq + "_left_y_map.txt", my, c.width, c.height);
}

void write_text(const std::string& path, const std::string& s) { write_file_atomic(path, s.data(), s.size()); }

void write_png(const std::string& path, const uint8_t* img, int w, int h) { evn::write_png(path, img, w, h, 1); }

std::array<double, 16> matrix_of(const Pose& p) {
  std::array<double, 16> m{};
  const Eigen::Matrix3d R = p.R();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) m[static_cast<size_t>(4 * r + c)] = R(r, c);
    m[static_cast<size_t>(4 * r + 3)] = p.p[r];
  }
  m[15] = 1;
  return m;
}

uint64_t sub_seed(uint64_t seed, uint64_t a, uint64_t b) {
  Rng r(seed * 0x9E3779B97F4A7C15ULL + a * 0xBF58476D1CE4E5B9ULL + b);
  return r.next_u64();
}

// ---- simulate_dataset's stages, in the order it runs them.

// Frame k at k / fps (mid-exposure), for every k whose exposure fits in [0, seconds].
std::vector<int64_t> frame_times(const SimulateOptions& o, double fps, int64_t end_us) {
  std::vector<int64_t> frame_t;
  const int64_t half_exp = static_cast<int64_t>(std::llround(o.exposure_ms * 500));
  for (int k = 0;; ++k) {
    const int64_t t = static_cast<int64_t>(std::llround(k * 1e6 / fps));
    if (t + half_exp > end_us) break;
    if (t - half_exp >= 0) frame_t.push_back(t);
  }
  if (frame_t.empty()) fail("simulate", o.seconds, " s holds no frame at ", fps, " Hz");
  return frame_t;
}

// Linear intensity of one exposure centred at t (us) seen by camera `cam`: the average of
// blur_subframes renders over exposure_ms; the depth of the middle one when `depth` is given.
void render_exposure(const SimulateOptions& o, const RigCamera& cam, const geometry::Renderer& renderer,
                     const geometry::Scene& scene, const geometry::Trajectory& traj, int64_t t, float* acc, float* depth) {
  const size_t px = static_cast<size_t>(cam.camera.width) * cam.camera.height;
  std::vector<float> one(px);
  std::fill(acc, acc + px, 0.f);
  const int nsub = o.exposure_ms > 0 ? o.blur_subframes : 1;
  for (int j = 0; j < nsub; ++j) {
    const double tt = static_cast<double>(t) * 1e-6 + (nsub > 1 ? (o.exposure_ms * 1e-3) * ((j + 0.5) / nsub - 0.5) : 0.0);
    const Pose T = traj.at(tt) * cam.T_body_cam;
    renderer.render(scene, T, one.data(), depth && j == nsub / 2 ? depth : nullptr);
    for (size_t i = 0; i < px; ++i) acc[i] += one[i] / static_cast<float>(nsub);
  }
}

// An 8-bit frame (exposure, gamma, read noise as the frame camera's) from camera `cam` at t.
std::vector<uint8_t> render_frame(const SimulateOptions& o, const RigCamera& cam, const geometry::Renderer& renderer,
                                  const geometry::Scene& scene, const geometry::Trajectory& traj, int64_t t, uint64_t seed) {
  const size_t px = static_cast<size_t>(cam.camera.width) * cam.camera.height;
  std::vector<float> acc(px);
  render_exposure(o, cam, renderer, scene, traj, t, acc.data(), nullptr);
  std::vector<uint8_t> img(px);
  encode_frame(acc.data(), px, o.read_noise, seed, img.data());
  return img;
}

// The frame camera's images (shared by the calibrations: the frame camera does not move on the
// rig): blurred over the exposure, encoded with read noise; the depth of the middle sub-render
// for DAVIS (NaN where nothing was hit).
struct Frames {
  std::vector<uint8_t> images;
  std::vector<float> depth;
  double seconds = 0;  // wall time
};
Frames render_frames(const SimulateOptions& o, const Rig& rig, const geometry::Renderer& frame_renderer,
                     const geometry::Scene& scene, const geometry::Trajectory& traj, const std::vector<int64_t>& frame_t,
                     int s) {
  const auto tf0 = std::chrono::steady_clock::now();
  const size_t fpx = static_cast<size_t>(rig.frame.camera.width) * rig.frame.camera.height;
  Frames fr;
  fr.images.resize(frame_t.size() * fpx);
  fr.depth.resize(o.depth && o.rig == RigKind::kDavis ? frame_t.size() * fpx : 0);
  std::vector<uint8_t>& frames = fr.images;
  std::vector<float>& depth = fr.depth;
  {
    std::vector<float> acc(fpx);
    for (size_t k = 0; k < frame_t.size(); ++k) {
      render_exposure(o, rig.frame, frame_renderer, scene, traj, frame_t[k], acc.data(),
                      depth.empty() ? nullptr : depth.data() + k * fpx);
      encode_frame(acc.data(), fpx, o.read_noise, sub_seed(o.seed, 2, (static_cast<uint64_t>(s) << 32) + k),
                   frames.data() + k * fpx);
    }
  }
  for (float& d : depth)
    if (d <= 0) d = std::nanf("");
  fr.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - tf0).count();
  return fr;
}

// ESIM on the event camera along the trajectory. The geometric step bound: no image point moves
// more than half a pixel per step (rotation plus translation seen at the nearest depth the scene
// allows, ~1 m).
events::EventStream simulate_events(const SimulateOptions& o, const RigCamera& ec, const geometry::Renderer& er,
                                    const geometry::Scene& scene, const geometry::Trajectory& traj, int64_t end_us,
                                    uint64_t seed, const std::function<void(double)>& progress, events::EsimStats* stats) {
  events::EsimOptions eo = o.esim;
  eo.seed = seed;
  events::EventSimulator sim(ec.camera.width, ec.camera.height, eo);
  events::EventStream ev;
  const double focal = std::max(ec.camera.fx, ec.camera.fy);
  auto step_limit = [&](int64_t t) {
    Eigen::Vector3d v, w;
    traj.velocity(static_cast<double>(t) * 1e-6, &v, &w);
    const double px_per_s = focal * (w.norm() + v.norm() / 1.0);
    return static_cast<int64_t>(px_per_s > 0 ? 0.5 / px_per_s * 1e6 : 1e9);
  };
  sim.run([&](int64_t t, float* img) { er.render(scene, traj.at(static_cast<double>(t) * 1e-6) * ec.T_body_cam, img); },
          0, end_us, &ev, progress, step_limit);
  *stats = sim.stats();
  return ev;
}

// Where a written sequence's events and frames are, relative to the dataset root.
struct SequenceFiles {
  std::string event_file, frame_pattern;
};

// DAVIS: MVSEC's layout (seqNN_data.hdf5 with the images, seqNN_gt.hdf5 with poses and depth, the
// camchain and rectification maps).
SequenceFiles write_mvsec_sequence(const std::string& out, const std::string& dir, const std::string& dname,
                                   const RigCamera& ec, const Rig& rig, const events::EventStream& ev, const Frames& fr,
                                   const std::vector<int64_t>& frame_t, const geometry::Trajectory& traj, int64_t end_us) {
  const int FW = rig.frame.camera.width, FH = rig.frame.camera.height;
  const std::vector<uint8_t>& frames = fr.images;
  const std::vector<float>& depth = fr.depth;
  std::string event_file, frame_pattern;
  events::MvsecFrames mf;
  mf.width = FW;
  mf.height = FH;
  mf.images = frames;
  mf.depth = depth;
  for (int64_t t : frame_t) mf.image_ts.push_back(static_cast<double>(t) * 1e-6);
  for (int64_t t = 0; t <= end_us; t += 10'000) {  // 100 Hz ground truth
    mf.pose_ts.push_back(static_cast<double>(t) * 1e-6);
    // MVSEC's convention, camera to world (T_world_cam), as EI-Nexus' PoseInterpolator reads it.
    mf.poses.push_back(matrix_of(traj.at(static_cast<double>(t) * 1e-6) * ec.T_body_cam));
  }
  event_file = dname + "/" + dname + "_data.hdf5";
  events::write_mvsec_hdf5(out + "/" + event_file, dir + "/" + dname + "_gt.hdf5", ev, mf);
  write_mvsec_calibration(dir, dname, ec.camera);
  frame_pattern = event_file + "#davis/left/image_raw";
  return {event_file, frame_pattern};
}

// TUM-VIE's layout: the events h5, left_images/ with their timestamps, 120 Hz mocap body poses and
// calibration.txt naming the rig's calibration json.
SequenceFiles write_tumvie_sequence(const std::string& out, const std::string& dir, const std::string& dname,
                                    const std::string& cal, const Rig& rig, const events::EventStream& ev,
                                    const Frames& fr, const std::vector<int64_t>& frame_t,
                                    const geometry::Trajectory& traj, int64_t end_us) {
  const int FW = rig.frame.camera.width, FH = rig.frame.camera.height;
  const size_t fpx = static_cast<size_t>(FW) * FH;
  const std::vector<uint8_t>& frames = fr.images;
  std::string event_file, frame_pattern;
  events::Hdf5WriteOptions ho;
  ho.blosc = events::hdf5_blosc_available();
  ho.gzip_level = ho.blosc ? 0 : 4;
  event_file = dname + "/" + dname + "-events_left.h5";
  events::write_hdf5_events(out + "/" + event_file, ev, ho);
  fs::create_directories(dir + "/left_images");
  std::string ts;
  for (size_t k = 0; k < frame_t.size(); ++k) {
    char fn[32];
    std::snprintf(fn, sizeof fn, "%05zu.png", k);
    write_png(dir + "/left_images/" + fn, frames.data() + k * fpx, FW, FH);
    ts += std::to_string(frame_t[k]) + "\n";
  }
  write_text(dir + "/image_timestamps_left.txt", ts);
  std::string mocap = "# timestamp[us] tx ty tz qx qy qz qw\n";
  char line[256];
  for (int64_t t = 0; t <= end_us; t += 8333) {  // 120 Hz body (IMU) poses
    const Pose p = traj.at(static_cast<double>(t) * 1e-6);
    std::snprintf(line, sizeof line, "%lld %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", static_cast<long long>(t), p.p.x(),
                  p.p.y(), p.p.z(), p.q.x(), p.q.y(), p.q.z(), p.q.w());
    mocap += line;
  }
  write_text(dir + "/mocap_data.txt", mocap);
  write_text(dir + "/calibration.txt", "camera-calibration" + cal + ".json\n");
  frame_pattern = dname + "/left_images/%05d.png";
  return {event_file, frame_pattern};
}

// Previews to look at: the middle frame, and the event window ending at the same instant (latest
// polarity, as the baseline's pseudo-image).
void write_previews(const std::string& out, const std::string& dname, const Rig& rig, const Frames& fr,
                    const std::vector<int64_t>& frame_t, const events::EventStream& ev, int64_t window) {
  const int FW = rig.frame.camera.width, FH = rig.frame.camera.height;
  const size_t fpx = static_cast<size_t>(FW) * FH;
  const std::vector<uint8_t>& frames = fr.images;
  fs::create_directories(out + "/previews");
  const size_t k = frame_t.size() / 2;
  write_png(out + "/previews/" + dname + "_frame.png", frames.data() + k * fpx, FW, FH);
  const events::EventStream win = ev.slice_time(frame_t[k] - window, frame_t[k]);
  const std::vector<uint8_t> bgr = events::latest_polarity_bgr(win);
  evn::write_png(out + "/previews/" + dname + "_events.png", bgr.data(), ev.width, ev.height, 3);
}

// Frames a task's event window can end at (a full window before it, room for the frame offset after).
std::vector<size_t> eligible_frames(const SimulateOptions& o, const std::vector<int64_t>& frame_t, int64_t window) {
  std::vector<size_t> eligible;
  const size_t min_off = o.rig == RigKind::kDavis ? 1 : 0;
  const size_t max_off = std::max(min_off, static_cast<size_t>(o.task_offset_frames));
  for (size_t k = 0; k < frame_t.size(); ++k)
    if (frame_t[k] >= window && k + max_off < frame_t.size()) eligible.push_back(k);
  return eligible;
}

// Tasks per (sequence, calibration): the same for every group, so a group's first task id is
// known without the groups before it (ranks simulate sequences apart).
size_t tasks_in_group(const SimulateOptions& o, const std::vector<int64_t>& frame_t, int64_t window) {
  return std::min(eligible_frames(o, frame_t, window).size(), static_cast<size_t>(o.tasks_per_group));
}

// The relative-pose tasks of one (sequence, calibration), ids from first_id, appended to the task
// list and its CSV.
void append_tasks(const SimulateOptions& o, const Rig& rig, const RigCamera& ec, const std::string& dname,
                  const std::string& cal, const SequenceFiles& files, const std::vector<int64_t>& frame_t,
                  const geometry::Trajectory& traj, int64_t window, int s, size_t c, const geometry::Renderer& er,
                  const geometry::Scene& scene, const std::string& out, size_t first_id, nlohmann::ordered_json& tasks,
                  std::string& csv) {
  const std::string& event_file = files.event_file;
  const std::string& frame_pattern = files.frame_pattern;
  // Tasks: event window ending at frame i's time, frame j = i + offset.
  Rng tr(sub_seed(o.seed, 4, (static_cast<uint64_t>(s) << 8) + c));
  const std::vector<size_t> eligible = eligible_frames(o, frame_t, window);
  const size_t min_off = o.rig == RigKind::kDavis ? 1 : 0;
  const size_t ntask = tasks_in_group(o, frame_t, window);
  for (size_t q = 0; q < ntask; ++q) {
    const size_t id = first_id + q;
    // Evenly spread over the sequence.
    const size_t i = eligible[ntask > 1 ? q * (eligible.size() - 1) / (ntask - 1) : eligible.size() / 2];
    // DAVIS: one sensor, so t1 != t0 (a zero offset would be the identity pose); TUM-VIE may
    // pair the two cameras at one instant (the extrinsics).
    const size_t j = i + min_off + tr.below(static_cast<uint64_t>(std::max(0, o.task_offset_frames - static_cast<int>(min_off))) + 1);
    const Pose T = relative_pose(traj, ec, frame_t[i], rig.frame, frame_t[j]);
    const Eigen::Matrix3d R = T.R();
    char ff[64];
    std::string frame_file = frame_pattern;
    if (o.rig == RigKind::kTumVie) {
      std::snprintf(ff, sizeof ff, "%05zu.png", j);
      frame_file = dname + "/left_images/" + ff;
    }
    nlohmann::ordered_json tj;
    tj["id"] = id;
    tj["sequence"] = dname;
    tj["calibration"] = cal;
    tj["event_file"] = event_file;
    tj["t0_us"] = frame_t[i];
    tj["event_window_us"] = window;
    tj["frame_file"] = frame_file;
    tj["frame_index"] = j;
    tj["t1_us"] = frame_t[j];
    tj["event_camera"] = camera_to_json(ec.camera);
    tj["frame_camera"] = camera_to_json(rig.frame.camera);
    tj["R_frame_event"] = {R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2)};
    tj["t_frame_event"] = {T.p.x(), T.p.y(), T.p.z()};
    if (o.oracle_frames) {  // what a frame camera in the event camera's place would see at t0
      char of[64];
      std::snprintf(of, sizeof of, "/oracle/%05zu.png", id);
      const std::vector<uint8_t> img = render_frame(o, ec, er, scene, traj, frame_t[i],
                                                    sub_seed(o.seed, 5, (static_cast<uint64_t>(s) << 32) + id));
      fs::create_directories(out + "/" + dname + "/oracle");
      write_png(out + "/" + dname + of, img.data(), ec.camera.width, ec.camera.height);
      tj["oracle_frame_file"] = dname + of;
    }
    tasks.push_back(tj);
    char row[512];
    std::snprintf(row, sizeof row, "%zu,%s,%s,%s,%lld,%lld,%s,%zu,%lld,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g,%.12g\n",
                  id, dname.c_str(), cal.c_str(), event_file.c_str(), static_cast<long long>(frame_t[i]),
                  static_cast<long long>(window), frame_file.c_str(), j, static_cast<long long>(frame_t[j]), R(0, 0),
                  R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2), T.p.x(), T.p.y(), T.p.z());
    csv += row;
  }
}

// dataset.json (rig, cameras, seed, textures, conventions, sequences), tasks.json, tasks.csv and,
// for TUM-VIE, the calibration jsons.
void write_dataset_files(const SimulateOptions& o, const std::string& out, const Rig& rig, double fps, int64_t window,
                         const std::vector<std::string>& names, const nlohmann::ordered_json& seqs,
                         const nlohmann::ordered_json& tasks, const std::string& csv) {
  const size_t ncal = rig.event.size();
  if (o.rig == RigKind::kTumVie)
    for (size_t c = 0; c < ncal; ++c)
      write_text(out + "/camera-calibration" + rig.calibration_names[c] + ".json", basalt_calibration(rig, c));
  nlohmann::ordered_json ds;
  ds["format"] = "evnexus-simulated-dataset";
  ds["version"] = 1;
  ds["rig"] = rig_name(o.rig);
  ds["seed"] = o.seed;
  ds["seconds"] = o.seconds;
  ds["profile"] = geometry::motion_profile_name(o.profile);
  ds["frame_rate_hz"] = fps;
  ds["event_window_us"] = window;
  ds["textures"] = names;
  ds["oracle_frames"] = o.oracle_frames;
  std::vector<std::string> holdout;
  for (const PhotoEntry& e : photo_registry())
    if (e.split == PhotoSplit::kValidation) holdout.push_back(e.id);
  ds["photo_validation_holdout"] = holdout;
  ds["conventions"] = "t in microseconds; poses T_a_b map b-frame points to a (X_a = R X_b + t), metres; "
                      "tasks: X_frame(t1) = R_frame_event X_event(t0) + t_frame_event; events in [t0 - window, t0)";
  if (o.rig == RigKind::kDavis)
    ds["mvsec_pose_convention"] = "seqNN_gt.hdf5 davis/left/pose [K,4,4]: T_world_cam (camera to world, MVSEC's "
                                  "convention) at pose_ts seconds, 100 Hz";
  ds["frame_camera"] = camera_to_json(rig.frame.camera);
  for (size_t c = 0; c < ncal; ++c) ds["event_camera"][rig.calibration_names[c]] = camera_to_json(rig.event[c].camera);
  ds["sequences"] = seqs;
  write_text(out + "/dataset.json", ds.dump(2) + "\n");
  nlohmann::ordered_json tl;
  tl["format"] = "evnexus-relative-pose-tasks";
  tl["version"] = 1;
  tl["rig"] = rig_name(o.rig);
  tl["conventions"] = ds["conventions"];
  tl["tasks"] = tasks;
  write_text(out + "/tasks.json", tl.dump(1) + "\n");
  write_text(out + "/tasks.csv", csv);
}

}  // namespace

SimulateReport simulate_dataset(const SimulateOptions& o, const std::string& out) {
  o.check();
  const auto wall0 = std::chrono::steady_clock::now();
  const Rig rig = o.rig == RigKind::kDavis ? Rig::davis() : Rig::tumvie(o.frame_scale, o.event_scale);
  const double fps = o.frame_rate_hz > 0 ? o.frame_rate_hz : rig.frame_rate_hz;
  const int64_t window = o.event_window_us > 0 ? o.event_window_us : (o.rig == RigKind::kDavis ? 100'000 : 20'000);
  const std::vector<PhotoSource> photos = resolve_photos(o.textures.empty() ? std::vector<std::string>{"training"} : o.textures);
  std::vector<std::string> names;
  for (const PhotoSource& p : photos) names.push_back(p.id);
  const std::vector<geometry::Texture> textures = load_textures(photos);
  fs::create_directories(out);
  const int64_t end_us = static_cast<int64_t>(std::llround(o.seconds * 1e6));
  const std::vector<int64_t> frame_t = frame_times(o, fps, end_us);
  const size_t ncal = rig.event.size();
  const geometry::Renderer frame_renderer(rig.frame.camera, {o.frame_supersample});
  std::vector<geometry::Renderer> event_renderers;
  for (const RigCamera& e : rig.event) event_renderers.emplace_back(e.camera, geometry::RenderOptions{o.event_supersample});
  std::vector<geometry::Renderer> oracle_renderers;  // the event cameras rendering frames, supersampled as frames are
  if (o.oracle_frames)
    for (const RigCamera& e : rig.event) oracle_renderers.emplace_back(e.camera, geometry::RenderOptions{o.frame_supersample});
  // Under mpirun the sequences are dealt round the ranks (sequence s to rank s mod R; each is
  // seeded by its index alone); every group's files are written by its rank, its records
  // (sequence entry, tasks, CSV rows, report) gathered on rank 0, which writes the dataset files
  // in sequence order: the same bytes as one process.
  const int R = dist::size(), me = dist::rank();
  const size_t per_group = tasks_in_group(o, frame_t, window);
  nlohmann::ordered_json mine = nlohmann::ordered_json::array();
  int64_t my_work = 0;
  for (int s = me; s < o.sequences; s += R) my_work += static_cast<int64_t>(ncal) * end_us / 1000;
  const bool show = o.progress && dist::is_root();
  Progress bar("simulate", my_work, "sim-ms");
  int64_t bar_done = 0;
  for (int s = me; s < o.sequences; s += R) {
    Rng rng(sub_seed(o.seed, 1, static_cast<uint64_t>(s)));
    const geometry::Scene scene = geometry::Scene::room(textures, o.room, rng);
    geometry::TrajectoryOptions to;
    to.profile = o.profile;
    to.seconds = o.seconds;
    const geometry::Trajectory traj = geometry::Trajectory::random(to, rng);
    char sname[32];
    std::snprintf(sname, sizeof sname, "seq%02d", s);
    const Frames fr = render_frames(o, rig, frame_renderer, scene, traj, frame_t, s);
    for (size_t c = 0; c < ncal; ++c) {
      const RigCamera& ec = rig.event[c];
      const std::string cal = rig.calibration_names[c];
      const std::string dname = o.rig == RigKind::kDavis ? std::string(sname) : std::string(sname) + "-calib" + cal;
      const std::string dir = out + "/" + dname;
      fs::create_directories(dir);
      const auto te0 = std::chrono::steady_clock::now();
      events::EsimStats esim;
      const events::EventStream ev = simulate_events(
          o, ec, event_renderers[c], scene, traj, end_us, sub_seed(o.seed, 3, (static_cast<uint64_t>(s) << 8) + c),
          [&](double f) {
            if (show) bar.update(bar_done + static_cast<int64_t>(f * static_cast<double>(end_us) / 1000), dname);
          },
          &esim);
      bar_done += end_us / 1000;
      const double event_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - te0).count();
      const SequenceFiles files = o.rig == RigKind::kDavis
                                      ? write_mvsec_sequence(out, dir, dname, ec, rig, ev, fr, frame_t, traj, end_us)
                                      : write_tumvie_sequence(out, dir, dname, cal, rig, ev, fr, frame_t, traj, end_us);
      write_previews(out, dname, rig, fr, frame_t, ev, window);
      nlohmann::ordered_json sj;
      sj["name"] = dname;
      sj["calibration"] = cal;
      sj["events"] = static_cast<int64_t>(ev.size());
      sj["frames"] = static_cast<int>(frame_t.size());
      sj["event_file"] = files.event_file;
      sj["scene_planes"] = scene.planes.size();
      const geometry::MotionStats ms = traj.stats();
      sj["mean_speed_m_s"] = ms.mean_speed;
      sj["mean_angular_rad_s"] = ms.mean_angular;
      nlohmann::ordered_json tasks = nlohmann::ordered_json::array();
      std::string csv;
      append_tasks(o, rig, ec, dname, cal, files, frame_t, traj, window, s, c,
                   o.oracle_frames ? oracle_renderers[c] : event_renderers[c], scene, out,
                   (static_cast<size_t>(s) * ncal + c) * per_group, tasks, csv);
      nlohmann::ordered_json g;
      g["group"] = static_cast<size_t>(s) * ncal + c;
      g["sequence"] = sj;
      g["tasks"] = tasks;
      g["csv"] = csv;
      g["report"] = {{"event_seconds", event_seconds}, {"frame_seconds", c == 0 ? fr.seconds : 0.0},
                     {"renders", esim.renders}, {"rejected", esim.rejected}, {"at_min_step", esim.at_min_step},
                     {"signal_events", esim.signal_events}, {"noise_events", esim.noise_events},
                     {"hot_events", esim.hot_events}, {"refractory_dropped", esim.refractory_dropped},
                     {"max_change_accepted", esim.max_change_accepted}};
      mine.push_back(g);
    }
  }
  if (show) bar.finish();
  SimulateReport rep;
  const std::vector<std::string> all = dist::gather_strings(mine.dump());
  if (!dist::is_root()) return rep;  // rank 0 reports and writes the dataset files
  std::vector<nlohmann::ordered_json> groups;
  for (const std::string& part : all)
    for (auto& g : nlohmann::ordered_json::parse(part)) groups.push_back(g);
  std::sort(groups.begin(), groups.end(), [](const auto& a, const auto& b) { return a["group"].template get<size_t>() < b["group"].template get<size_t>(); });
  nlohmann::ordered_json tasks = nlohmann::ordered_json::array(), seqs = nlohmann::ordered_json::array();
  std::string csv = "id,sequence,calibration,event_file,t0_us,event_window_us,frame_file,frame_index,t1_us,"
                    "R00,R01,R02,R10,R11,R12,R20,R21,R22,tx,ty,tz\n";
  for (const auto& g : groups) {
    const auto& sj = g["sequence"];
    const auto& r = g["report"];
    SequenceReport sr;
    sr.name = sj["name"].get<std::string>();
    sr.calibration = sj["calibration"].get<std::string>();
    sr.events = sj["events"].get<int64_t>();
    sr.frames = sj["frames"].get<int>();
    sr.event_seconds = r["event_seconds"].get<double>();
    sr.frame_seconds = r["frame_seconds"].get<double>();
    sr.esim.renders = r["renders"].get<int64_t>();
    sr.esim.rejected = r["rejected"].get<int64_t>();
    sr.esim.at_min_step = r["at_min_step"].get<int64_t>();
    sr.esim.signal_events = r["signal_events"].get<int64_t>();
    sr.esim.noise_events = r["noise_events"].get<int64_t>();
    sr.esim.hot_events = r["hot_events"].get<int64_t>();
    sr.esim.refractory_dropped = r["refractory_dropped"].get<int64_t>();
    sr.esim.max_change_accepted = r["max_change_accepted"].get<double>();
    rep.sequences.push_back(sr);
    seqs.push_back(sj);
    for (const auto& t : g["tasks"]) tasks.push_back(t);
    csv += g["csv"].get<std::string>();
  }
  write_dataset_files(o, out, rig, fps, window, names, seqs, tasks, csv);
  rep.tasks = static_cast<int>(tasks.size());
  rep.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  return rep;
}

std::vector<RigCamera> read_basalt_calibration(const std::string& path) {
  std::ifstream f(path);
  if (!f) fail("calibration", path, ": cannot open");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(f);
  } catch (const std::exception& e) {
    fail("calibration", path, ": not valid JSON: ", e.what());
  }
  auto need = [&](const nlohmann::json& o, const char* key, const std::string& where) -> const nlohmann::json& {
    if (!o.is_object() || !o.contains(key)) fail("calibration", path, ": ", where, " lacks '", key, "'");
    return o.at(key);
  };
  auto num = [&](const nlohmann::json& o, const char* key, const std::string& where) {
    const nlohmann::json& v = need(o, key, where);
    if (!v.is_number()) fail("calibration", path, ": ", where, ".", key, " is not a number: ", v.dump());
    return v.get<double>();
  };
  const nlohmann::json& v = need(j, "value0", "the top level");
  const nlohmann::json &T = need(v, "T_imu_cam", "value0"), &I = need(v, "intrinsics", "value0"),
                       &R = need(v, "resolution", "value0");
  if (!T.is_array() || !I.is_array() || !R.is_array() || T.size() != I.size() || I.size() != R.size() || I.empty())
    fail("calibration", path, ": T_imu_cam, intrinsics and resolution must be arrays of one size (got ", T.size(), ", ",
         I.size(), ", ", R.size(), ")");
  std::vector<RigCamera> cams;
  for (size_t k = 0; k < I.size(); ++k) {
    const std::string w = "camera " + std::to_string(k);
    RigCamera rc;
    double v7[7];  // in key order, so the first missing key is the one reported
    const char* keys[7] = {"px", "py", "pz", "qx", "qy", "qz", "qw"};
    for (int i = 0; i < 7; ++i) v7[i] = num(T[k], keys[i], w);
    rc.T_body_cam.p = Eigen::Vector3d(v7[0], v7[1], v7[2]);
    rc.T_body_cam.q = Eigen::Quaterniond(v7[6], v7[3], v7[4], v7[5]);
    if (std::abs(rc.T_body_cam.q.norm() - 1) > 1e-3)
      fail("calibration", path, ": ", w, " quaternion has norm ", rc.T_body_cam.q.norm(), ", expected 1");
    rc.T_body_cam.q.normalize();
    const nlohmann::json& type = need(I[k], "camera_type", w);
    const nlohmann::json& in = need(I[k], "intrinsics", w);
    const std::string ty = type.is_string() ? type.get<std::string>() : "";
    Camera& c = rc.camera;
    c.fx = num(in, "fx", w + ".intrinsics");
    c.fy = num(in, "fy", w + ".intrinsics");
    c.cx = num(in, "cx", w + ".intrinsics");
    c.cy = num(in, "cy", w + ".intrinsics");
    if (ty == "kb4") {
      c.model = CameraModel::kKB4;
      for (int i = 0; i < 4; ++i) c.dist[static_cast<size_t>(i)] = num(in, ("k" + std::to_string(i + 1)).c_str(), w);
    } else if (ty == "pinhole") {
      c.model = CameraModel::kPinhole;
    } else if (ty == "pinhole-radtan8" || ty == "radtan8" || ty == "radtan") {
      c.model = CameraModel::kRadTan;
      const char* rk[4] = {"k1", "k2", "p1", "p2"};
      for (int i = 0; i < 4; ++i) c.dist[static_cast<size_t>(i)] = num(in, rk[i], w);
    } else {
      fail("calibration", path, ": ", w, " has camera_type '", type.dump(), "', supported: kb4, pinhole, pinhole-radtan8");
    }
    if (!R[k].is_array() || R[k].size() != 2 || !R[k][0].is_number_integer() || !R[k][1].is_number_integer())
      fail("calibration", path, ": ", w, " resolution is ", R[k].dump(), ", expected [width, height]");
    c.width = R[k][0].get<int>();
    c.height = R[k][1].get<int>();
    c.check();
    cams.push_back(rc);
  }
  return cams;
}

}  // namespace evn::train
