// The simulator's datasets: determinism to the byte, read-back through the event readers and the
// calibration parser, task ground truth consistent with the rig.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>

#include "core/error.h"
#include "core/parallel.h"
#include "events/readers.h"
#include "train/pose_tasks.h"
#include "train/simulate.h"
#include "events/hdf5_events.h"

using namespace evn;
using namespace evn::train;
namespace fs = std::filesystem;

namespace {

#define NEED_PHOTOS()                                                                               \
  if (!fs::is_directory(photo_directory())) {                                                        \
    GTEST_SKIP() << "photo directory " << photo_directory() << " missing: install opencv-doc (setup)"; \
  }

std::map<std::string, std::string> read_tree(const std::string& dir) {
  std::map<std::string, std::string> m;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) {
      std::ifstream f(e.path(), std::ios::binary);
      m[fs::relative(e.path(), dir).string()] = std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    }
  return m;
}

SimulateOptions small(RigKind rig) {
  SimulateOptions o;
  o.rig = rig;
  o.seconds = rig == RigKind::kDavis ? 0.13 : 0.12;
  o.textures = {"baboon.jpg", "fruits.jpg", "board.jpg"};
  o.frame_scale = 0.25;  // TUM-VIE: 256x256 frames, 320x180 events
  o.event_scale = 0.25;
  o.event_window_us = 30'000;
  o.tasks_per_group = 2;
  o.task_offset_frames = 1;
  o.progress = false;
  o.seed = 4;
  return o;
}

std::string tmpdir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("evn_sim_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  return p.string();
}

}  // namespace

// The oracle frame is what a frame camera in the event camera's place would see at t0. On the DAVIS
// rig the two are one sensor, so without read noise the oracle frame must equal the frame recorded
// at t0, pixel for pixel.
TEST(Simulate, OracleFramesAreTheEventCamerasView) {
  NEED_PHOTOS();
  SimulateOptions o = small(RigKind::kDavis);
  o.read_noise = 0;
  o.oracle_frames = true;
  const std::string a = tmpdir("oracle");
  simulate_dataset(o, a);
  const auto tasks = nlohmann::json::parse(read_tree(a).at("tasks.json"));
  const std::vector<double> ts = events::read_hdf5_f64(a + "/seq00/seq00_data.hdf5", "/davis/left/image_raw_ts");
  ASSERT_FALSE(tasks["tasks"].empty());
  for (const auto& t : tasks["tasks"]) {
    const int64_t t0 = t["t0_us"].get<int64_t>();
    int64_t k = -1;
    for (size_t i = 0; i < ts.size(); ++i)
      if (std::llround(ts[i] * 1e6) == t0) k = static_cast<int64_t>(i);
    ASSERT_GE(k, 0) << "no frame at t0 = " << t0;
    const cv::Mat oracle = load_frame(a, t["oracle_frame_file"].get<std::string>(), 0);
    const cv::Mat frame = load_frame(a, "seq00/seq00_data.hdf5#/davis/left/image_raw", k);
    ASSERT_EQ(oracle.size(), frame.size());
    EXPECT_EQ(cv::norm(oracle, frame, cv::NORM_INF), 0.0) << "task " << t["id"];
    // The task's own frame (t1 > t0) is another view: it must differ.
    const cv::Mat later = load_frame(a, "seq00/seq00_data.hdf5#/davis/left/image_raw", t["frame_index"].get<int64_t>());
    EXPECT_GT(cv::norm(oracle, later, cv::NORM_L1), 0.0);
  }
  fs::remove_all(a);
}

TEST(Simulate, DavisDatasetIsDeterministicAndReadsBack) {
  NEED_PHOTOS();
  const SimulateOptions o = small(RigKind::kDavis);
  const std::string a = tmpdir("davis_a"), b = tmpdir("davis_b");
  const SimulateReport ra = simulate_dataset(o, a);
  set_num_threads(1);
  simulate_dataset(o, b);  // another thread count: the same bytes
  set_num_threads(0);
  const auto ta = read_tree(a), tb = read_tree(b);
  ASSERT_EQ(ta.size(), tb.size());
  for (const auto& [name, bytes] : ta) EXPECT_TRUE(tb.count(name) && tb.at(name) == bytes) << name << " differs";
  ASSERT_EQ(ra.sequences.size(), 1u);
  EXPECT_TRUE(ta.count("seq00/seq00_data.hdf5") && ta.count("seq00/seq00_gt.hdf5") && ta.count("tasks.json") &&
              ta.count("previews/seq00_frame.png"));
  // Events read back through the MVSEC reader: sorted, on the 346x260 sensor, both polarities.
  events::EventFileInfo info;
  const events::EventStream ev = events::read_event_file(a + "/seq00/seq00_data.hdf5", INT64_MIN, INT64_MAX, &info);
  ev.check("simulated");
  EXPECT_EQ(info.format, "mvsec-h5");
  EXPECT_EQ(ev.width, 346);
  EXPECT_EQ(ev.height, 260);
  EXPECT_EQ(static_cast<int64_t>(ev.size()), ra.sequences[0].events);
  EXPECT_GT(ev.size(), 10000u);
  const size_t pos = ev.count_positive();
  EXPECT_GT(pos, ev.size() / 5);
  EXPECT_LT(pos, ev.size() * 4 / 5);
  // The tasks: windows inside the recording, rotations orthonormal.
  const auto tasks = nlohmann::json::parse(ta.at("tasks.json"));
  ASSERT_EQ(tasks["tasks"].size(), 2u);
  for (const auto& t : tasks["tasks"]) {
    EXPECT_GE(t["t0_us"].get<int64_t>(), t["event_window_us"].get<int64_t>());
    Eigen::Matrix3d R;
    for (int k = 0; k < 9; ++k) R(k / 3, k % 3) = t["R_frame_event"][k].get<double>();
    EXPECT_NEAR((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 0, 1e-9);
    if (t["t0_us"] == t["t1_us"]) {
      EXPECT_NEAR((R - Eigen::Matrix3d::Identity()).norm(), 0, 1e-9);  // same sensor, same instant
    }
  }
  fs::remove_all(a);
  fs::remove_all(b);
}

TEST(Simulate, TumVieLayoutCalibrationsAndTaskPoses) {
  NEED_PHOTOS();
  SimulateOptions o = small(RigKind::kTumVie);
  o.task_offset_frames = 0;  // t1 = t0: the relative pose is the rig's extrinsic frame <- event
  const std::string d = tmpdir("tumvie");
  const SimulateReport r = simulate_dataset(o, d);
  ASSERT_EQ(r.sequences.size(), 2u);  // one sequence under calibrations A and B
  const Rig rig = Rig::tumvie(0.25, 0.25);
  for (int c = 0; c < 2; ++c) {
    const std::string cal = c == 0 ? "A" : "B";
    const std::string seq = d + "/seq00-calib" + cal;
    // Calibration json parses back to the rig's cameras and extrinsics.
    const std::vector<RigCamera> cams = read_basalt_calibration(d + "/camera-calibration" + cal + ".json");
    ASSERT_EQ(cams.size(), 2u);
    const RigCamera* want[2] = {&rig.frame, &rig.event[static_cast<size_t>(c)]};
    for (int k = 0; k < 2; ++k) {
      EXPECT_EQ(cams[static_cast<size_t>(k)].camera.width, want[k]->camera.width);
      EXPECT_NEAR(cams[static_cast<size_t>(k)].camera.fx, want[k]->camera.fx, 1e-9);
      EXPECT_NEAR(cams[static_cast<size_t>(k)].camera.dist[3], want[k]->camera.dist[3], 1e-12);
      EXPECT_NEAR((cams[static_cast<size_t>(k)].T_body_cam.p - want[k]->T_body_cam.p).norm(), 0, 1e-12);
      EXPECT_NEAR(cams[static_cast<size_t>(k)].T_body_cam.q.angularDistance(want[k]->T_body_cam.q), 0, 1e-9);
    }
    // Events: the TUM-VIE h5 with ms_to_idx, through the generic reader, with a window.
    events::EventFileInfo info;
    const events::EventStream ev = events::read_event_file(seq + "/seq00-calib" + cal + "-events_left.h5", INT64_MIN,
                                                           INT64_MAX, &info);
    ev.check("simulated tumvie");
    EXPECT_EQ(ev.width, 320);
    EXPECT_EQ(ev.height, 180);
    const events::EventStream w = events::read_event_file(seq + "/seq00-calib" + cal + "-events_left.h5", 50'000, 80'000);
    EXPECT_EQ(w.size(), ev.slice_time(50'000, 80'000).size());
    // Frames and timestamps.
    std::ifstream ts(seq + "/image_timestamps_left.txt");
    int n = 0;
    for (std::string line; std::getline(ts, line);) {
      char fn[32];
      std::snprintf(fn, sizeof fn, "/left_images/%05d.png", n);
      EXPECT_TRUE(fs::exists(seq + fn)) << fn;
      ++n;
    }
    EXPECT_EQ(n, r.sequences[static_cast<size_t>(c)].frames);
    EXPECT_TRUE(fs::exists(seq + "/mocap_data.txt"));
  }
  // Same-instant tasks carry exactly the extrinsic T_frame_event = T_body_frame^-1 T_body_event.
  std::ifstream tf(d + "/tasks.json");
  const auto tasks = nlohmann::json::parse(tf);
  ASSERT_EQ(tasks["tasks"].size(), 4u);
  for (const auto& t : tasks["tasks"]) {
    const size_t c = t["calibration"] == "A" ? 0 : 1;
    const geometry::Pose want = rig.frame.T_body_cam.inverse() * rig.event[c].T_body_cam;
    Eigen::Matrix3d R;
    for (int k = 0; k < 9; ++k) R(k / 3, k % 3) = t["R_frame_event"][k].get<double>();
    const Eigen::Vector3d tt(t["t_frame_event"][0].get<double>(), t["t_frame_event"][1].get<double>(),
                             t["t_frame_event"][2].get<double>());
    EXPECT_NEAR((R - want.R()).norm(), 0, 1e-9);
    EXPECT_NEAR((tt - want.p).norm(), 0, 1e-9);
    EXPECT_EQ(t["event_camera"]["model"], "kb4");
  }
  fs::remove_all(d);
}

TEST(Simulate, BadInputsGiveClearErrors) {
  SimulateOptions o;
  o.seconds = -1;
  EXPECT_THROW(o.check(), Error);
  EXPECT_THROW(rig_from_name("kinect"), Error);
  const std::string bad = tmpdir("calib") + ".json";
  {
    std::ofstream(bad) << R"({"value0": {"T_imu_cam": [{"px": 0}], "intrinsics": [{}], "resolution": [[1, 1]]}})";
  }
  try {
    read_basalt_calibration(bad);
    ADD_FAILURE() << "accepted a calibration without py";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("lacks 'py'"), std::string::npos) << e.what();
  }
  fs::remove(bad);
  SimulateOptions p = small(RigKind::kDavis);
  p.textures = {"/nonexistent/photo.png"};
  EXPECT_THROW(simulate_dataset(p, tmpdir("nophotos")), Error);
}
