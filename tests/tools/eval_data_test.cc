// The MVSEC-RPE task builder on the benchmark's own pair lists (../shared/data/mvsec_rpe): tiny
// MVSEC-layout files (8x8 frames, as many depth frames as the lists index) whose camera moves
// along a known trajectory, so every task's frames, times and T_0to1 = pose1 inv(pose0) can be
// checked against the closed form.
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

// T_cam_world at t seconds: a constant-rate turn about a fixed axis and a straight drift (exact
// under lerp + slerp between samples).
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

// <root>/<seq>_data.hdf5 and _gt.hdf5 with `frames` depth frames at 20 Hz from t = 1 s, poses at
// 100 Hz covering them; camchain-imucam-<scene>.yaml with cam0's rectification.
void write_sequence(const std::string& root, const std::string& seq, const std::string& scene, int frames) {
  events::MvsecFrames f;
  f.width = f.height = 8;
  for (int k = 0; k < frames; ++k) f.image_ts.push_back(1.0 + 0.05 * k);
  f.images.assign(static_cast<size_t>(frames) * 64, 128);
  f.depth.assign(static_cast<size_t>(frames) * 64, 2.f);
  for (double t = 0.99; t < 1.0 + 0.05 * frames + 0.02; t += 0.01) {
    f.pose_ts.push_back(t);
    const Eigen::Matrix4d m = pose_at(t).matrix();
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
      const Eigen::Isometry3d T = pose_at(t1) * pose_at(t0).inverse();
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
