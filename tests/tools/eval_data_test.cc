// The MVSEC-RPE task builder on the benchmark's own pair lists (../shared/data/mvsec_rpe): tiny
// MVSEC-layout files (8x8 frames, as many depth frames as the lists index) whose camera moves
// along a known trajectory, so every task's frames, times and ground truth can be checked against
// the closed form: the stored pose P is camera to world (MVSEC), EI-Nexus' PoseInterpolator
// inverts it, so T_0to1 = pose1 inv(pose0) = inv(P1) P0.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/error.h"
#include "events/hdf5_events.h"
#include "geometry/rectify.h"
#include "tools/eval_data.h"

using namespace evn;

namespace {

namespace fs = std::filesystem;

// The stored pose, T_world_cam at t seconds: a constant-rate turn about a fixed axis and a straight
// drift (exact under lerp + slerp between samples).
Eigen::Isometry3d pose_at(double t) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(0.02 * t, Eigen::Vector3d(0.2, 1, -0.1).normalized()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(0.3 * t, -0.05 * t, 0.1 * t + 1);
  return T;
}

std::string shared_pairs() {
  const char* s = std::getenv("EVN_SHARED_DIR");
  return std::string(s ? s : "../shared") + "/data/mvsec_rpe";
}

// <root>/<seq>_data.hdf5 and _gt.hdf5 with `frames` depth frames every frame_dt s from t = 1 s,
// poses (pose(t), stored as given) every pose_dt s from 0.99 s covering them; camchain-imucam-
// <scene>.yaml with cam0's rectification.
void write_sequence(const std::string& root, const std::string& seq, const std::string& scene, int frames,
                    Eigen::Isometry3d (*pose)(double) = pose_at, double frame_dt = 0.05, double pose_dt = 0.01) {
  events::MvsecFrames f;
  f.width = f.height = 8;
  for (int k = 0; k < frames; ++k) f.image_ts.push_back(1.0 + frame_dt * k);
  f.images.assign(static_cast<size_t>(frames) * 64, 128);
  f.depth.assign(static_cast<size_t>(frames) * 64, 2.f);
  for (double t = 0.99; t < 1.0 + frame_dt * frames + 2 * pose_dt; t += pose_dt) {
    f.pose_ts.push_back(t);
    const Eigen::Matrix4d m = pose(t).matrix();
    std::array<double, 16> a;
    for (int i = 0; i < 16; ++i) a[static_cast<size_t>(i)] = m(i / 4, i % 4);
    f.poses.push_back(a);
  }
  events::EventStream ev;
  ev.width = ev.height = 8;
  for (int i = 0; i < 100; ++i) ev.push(static_cast<uint16_t>(i % 8), static_cast<uint16_t>(i / 8 % 8), 1'000'000 + 1000 * i, 1);
  events::write_mvsec_hdf5(root + "/" + seq + "_data.hdf5", root + "/" + seq + "_gt.hdf5", ev, f, 0);
  geometry::KalibrCamera k;
  k.camera.model = geometry::CameraModel::kKB4;
  k.camera.width = k.camera.height = 8;
  k.camera.fx = 5.5, k.camera.fy = 5.25, k.camera.cx = 3.5, k.camera.cy = 3.25;
  k.camera.dist = {-0.04, 0.01, -0.05, 0.02};
  k.has_rectification = true;
  k.P_rect.leftCols<3>() = k.camera.K();
  geometry::write_kalibr_camchain(root + "/camchain-imucam-" + scene + ".yaml", {k});
}

}  // namespace

TEST(MvsecRpe, SharedPairListsIndexTheTrimmedDepthFrames) {
  const std::string pairs = shared_pairs();
  if (!fs::exists(pairs + "/outdoor_day1_final_indices.txt"))
    GTEST_SKIP() << pairs << " absent: the MVSEC-RPE pair lists come with ../shared";
  const std::string root = (fs::temp_directory_path() / "evn_mvsec_rpe_test").string();
  fs::create_directories(root);
  // The lists index up to 5053 (outdoor_day1) and 243 + 130 (indoor_flying4) after the [20:-40] trim.
  write_sequence(root, "outdoor_day1", "outdoor_day", 5200);
  write_sequence(root, "indoor_flying4", "indoor_flying", 520);
  const nlohmann::json tj =
      tools::mvsec_rpe_tasks(root, {"indoor_flying4", "outdoor_day1"}, pairs, 20, 40, 400'000, "auto");
  const auto& tasks = tj.at("tasks");
  std::map<std::string, int> count;
  for (const auto& t : tasks) ++count[t.at("sequence").get<std::string>()];
  EXPECT_EQ(count["indoor_flying4"], 30);  // METHOD B 4.1's counts
  EXPECT_EQ(count["outdoor_day1"], 570);
  // Line by line against the files: frames, times and the closed-form relative pose.
  size_t i = 0;
  for (const std::string seq : {"indoor_flying4", "outdoor_day1"}) {
    std::ifstream in(pairs + "/" + seq + "_final_indices.txt");
    for (std::string line; std::getline(in, line);) {
      std::istringstream ss(line);
      int i0, i1;
      if (!(ss >> i0 >> i1)) continue;
      ASSERT_LT(i, tasks.size());
      const auto& t = tasks[i++];
      ASSERT_EQ(t.at("sequence"), seq);
      // Depth frame j of the trimmed list is frame 20 + j (all lie inside the pose span); its
      // nearest image has the same timestamp.
      const double t0 = 1.0 + 0.05 * (20 + i0), t1 = 1.0 + 0.05 * (20 + i1);
      EXPECT_EQ(t.at("frame_index").get<int64_t>(), 20 + i1) << line;
      EXPECT_EQ(t.at("t0_us").get<int64_t>(), std::llround(t0 * 1e6)) << line;
      EXPECT_EQ(t.at("event_window_us").get<int64_t>(), 400'000);
      const Eigen::Isometry3d T = pose_at(t1).inverse() * pose_at(t0);  // inv(P1) P0
      EXPECT_TRUE(t.at("event_window_end_inclusive").get<bool>());
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c)
          EXPECT_NEAR(t.at("R_frame_event")[static_cast<size_t>(3 * r + c)].get<double>(), T.linear()(r, c), 1e-9) << line;
        EXPECT_NEAR(t.at("t_frame_event")[static_cast<size_t>(r)].get<double>(), T.translation()[r], 1e-9) << line;
      }
      EXPECT_EQ(t.at("event_camera").at("fx").get<double>(), 5.5);  // cam0's unrectified K, as the protocol
      EXPECT_EQ(t.at("event_camera").at("model").get<std::string>(), "pinhole");
      // cam0 has a rectification but no x/y map files: maps built from the camchain.
      EXPECT_EQ(t.at("event_rectify").at("calibration"), "camchain-imucam-" + std::string(seq == "outdoor_day1" ? "outdoor_day" : "indoor_flying") + ".yaml");
    }
  }
  EXPECT_EQ(i, tasks.size());
  // A list that indexes past the trimmed frames is refused, naming the file and line.
  const std::string bad = root + "/bad";
  fs::create_directories(bad);
  std::ofstream(bad + "/indoor_flying4_final_indices.txt") << "1 2\n17 999\n";
  try {
    tools::mvsec_rpe_tasks(root, {"indoor_flying4"}, bad, 20, 40, 400'000, "off");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("indoor_flying4_final_indices.txt:2"), std::string::npos) << e.what();
  }
  fs::remove_all(root);
}

namespace {
// A camera that turns fast (non-uniformly) while it translates: the two pose conventions give
// clearly different relative poses, and stored samples 0.1 s apart make the interpolation matter.
Eigen::Isometry3d turning_pose(double t) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(0.8 * t * t, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(0.3 * t, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = Eigen::Vector3d(0.9 * t, 0.2 * std::sin(3 * t), -0.4 * t);
  return T;
}
}  // namespace

// The expected T_0to1 built independently of the builder: PoseInterpolator's lerp + slerp of the
// stored camera-to-world samples at each depth timestamp, inverted, T_0to1 = pose1 inv(pose0).
TEST(MvsecRpe, GroundTruthFollowsEiNexusPoseInterpolator) {
  const std::string root = (fs::temp_directory_path() / "evn_mvsec_convention_test").string();
  fs::create_directories(root + "/pairs");
  const int frames = 40;  // depth frames every 0.03 s, poses every 0.1 s: every depth time interpolates
  write_sequence(root, "indoor_flying1", "indoor_flying", frames, turning_pose, 0.03, 0.1);
  std::ofstream(root + "/pairs/indoor_flying1_final_indices.txt") << "0 5\n3 11\n7 30\n12 13\n";
  const nlohmann::json tasks = tools::mvsec_rpe_tasks(root, {"indoor_flying1"}, root + "/pairs", 1, 1, 400'000, "off");
  std::vector<double> pts;
  std::vector<Eigen::Isometry3d> P;
  for (double t = 0.99; t < 1.0 + 0.03 * frames + 0.2; t += 0.1) pts.push_back(t), P.push_back(turning_pose(t));
  auto interpolated = [&](double d) {  // P(d): translation lerp, rotation slerp between the bracketing samples
    size_t i = 0;
    while (i + 2 < pts.size() && pts[i + 1] <= d) ++i;
    const double a = (d - pts[i]) / (pts[i + 1] - pts[i]);
    const Eigen::Quaterniond q = Eigen::Quaterniond(P[i].linear()).slerp(a, Eigen::Quaterniond(P[i + 1].linear()));
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = q.toRotationMatrix();
    T.translation() = (1 - a) * P[i].translation() + a * P[i + 1].translation();
    return T;
  };
  const int pairs[4][2] = {{0, 5}, {3, 11}, {7, 30}, {12, 13}};
  ASSERT_EQ(tasks.at("tasks").size(), 4u);
  double convention_gap = 0;
  for (int k = 0; k < 4; ++k) {
    const auto& t = tasks.at("tasks")[static_cast<size_t>(k)];
    // The trim [1:-1] of the depth frames inside the pose span: list index j is frame 1 + j.
    const double d0 = 1.0 + 0.03 * (1 + pairs[k][0]), d1 = 1.0 + 0.03 * (1 + pairs[k][1]);
    const Eigen::Isometry3d pose0 = interpolated(d0).inverse(), pose1 = interpolated(d1).inverse();  // PoseInterpolator
    const Eigen::Isometry3d want = pose1 * pose0.inverse();
    // What the stored matrices would give read the other way round (world to camera).
    const Eigen::Isometry3d other = interpolated(d1) * interpolated(d0).inverse();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) {
        EXPECT_NEAR(t.at("R_frame_event")[static_cast<size_t>(3 * r + c)].get<double>(), want.linear()(r, c), 1e-9) << k;
        convention_gap = std::max(convention_gap, std::abs(want.linear()(r, c) - other.linear()(r, c)));
      }
      EXPECT_NEAR(t.at("t_frame_event")[static_cast<size_t>(r)].get<double>(), want.translation()[r], 1e-9) << k;
      convention_gap = std::max(convention_gap, std::abs(want.translation()[r] - other.translation()[r]));
    }
    // Events [image_ts - 0.4 s, image_ts]: an event exactly at view 0's image time is in.
    EXPECT_EQ(t.at("t0_us").get<int64_t>(), std::llround(d0 * 1e6));
    const auto [tb, te] = tools::event_window(t);
    EXPECT_EQ(tb, std::llround(d0 * 1e6) - 400'000);
    EXPECT_EQ(te, std::llround(d0 * 1e6) + 1);
  }
  EXPECT_GT(convention_gap, 0.05);  // the test tells the two conventions apart
  // Tasks without the flag keep the half-open window [t0 - window, t0).
  const auto [b, e] = tools::event_window({{"t0_us", 1000}, {"event_window_us", 100}});
  EXPECT_EQ(b, 900);
  EXPECT_EQ(e, 1000);
  fs::remove_all(root);
}
