// Stage-2 self-distillation: the pseudo-label filters and the epipolar confidence on known
// two-view geometry, the loss by hand and by a double-precision gradcheck, the target-data reader
// on both layouts, and the stage end to end: poses never enter training, and a resumed run ends on
// the bytes of an uninterrupted one (student, EMA teacher, optimizer).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "core/error.h"
#include "core/parallel.h"
#include "core/safetensors.h"
#include "events/hdf5_events.h"
#include "geometry/fundamental.h"
#include "nn/layers.h"
#include "tests/common/gradcheck.h"
#include "train/config.h"
#include "train/distill.h"
#include "train/photos.h"
#include "train/simulate.h"

using namespace evn;
using namespace evn::train;
namespace fs = std::filesystem;

namespace {

std::string tmpdir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("evn_distill_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

Tensor unit_rows(const std::vector<std::vector<float>>& rows) {
  const int64_t n = static_cast<int64_t>(rows.size()), d = static_cast<int64_t>(rows[0].size());
  Tensor t({n, d});
  for (int64_t i = 0; i < n; ++i) {
    double s = 0;
    for (float v : rows[static_cast<size_t>(i)]) s += v * v;
    for (int64_t k = 0; k < d; ++k) t[i * d + k] = static_cast<float>(rows[static_cast<size_t>(i)][static_cast<size_t>(k)] / std::sqrt(s));
  }
  return t;
}

nn::Features features(const std::vector<Eigen::Vector2d>& kp, const Tensor& desc, float score = 0.5f) {
  nn::Features f;
  const int64_t n = static_cast<int64_t>(kp.size());
  f.kp.keypoints = Tensor({n, 2});
  f.kp.scores = Tensor({n});
  for (int64_t i = 0; i < n; ++i) {
    f.kp.keypoints[2 * i] = static_cast<float>(kp[static_cast<size_t>(i)].x());
    f.kp.keypoints[2 * i + 1] = static_cast<float>(kp[static_cast<size_t>(i)].y());
    f.kp.scores[i] = score;
  }
  f.kp.descriptors = desc;
  return f;
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

}  // namespace

// Two views of 24 points on a grid of depths: view 0 is the teacher's event crop, view 1 the frame.
// Each filter is made to drop one chosen match; the outlier's confidence is exp(-Sampson) to the
// true fundamental matrix (RANSAC recovers it from the exact inliers).
TEST(DistillLabels, FiltersAndEpipolarConfidence) {
  Eigen::Matrix3d K;
  K << 150, 0, 80, 0, 150, 60, 0, 0, 1;
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.1, Eigen::Vector3d(0.2, 1, 0.1).normalized()).toRotationMatrix();
  const Eigen::Vector3d t(1, 0.2, 0.1);
  const Eigen::Matrix3d F = K.inverse().transpose() * skew(t) * R * K.inverse();
  std::vector<Eigen::Vector2d> x0, x1;
  for (int i = 0; i < 24; ++i) {
    const Eigen::Vector3d X((i % 6 - 2.5) * 0.6, (i / 6 - 1.5) * 0.6, 3 + (i * 7 % 5) * 0.7);
    const Eigen::Vector3d a = K * X, b = K * (R * X + t);
    x0.push_back(a.hnormalized());
    x1.push_back(b.hnormalized());
  }
  const int outlier = 23;
  x1[outlier] += Eigen::Vector2d(0, 6);  // 6 px off its epipolar line (mostly)
  const int64_t N = 24, D = 32;
  std::vector<std::vector<float>> rows(N, std::vector<float>(D, 0.f));
  for (int i = 0; i < N; ++i) rows[static_cast<size_t>(i)][static_cast<size_t>(i)] = 1;
  const Tensor desc = unit_rows(rows);
  const nn::Features te = features(x0, desc), image = features(x1, desc);
  Eigen::Matrix3d H = Eigen::Matrix3d::Identity();
  H(0, 2) = 3, H(1, 2) = -2;  // the student's crop is shifted
  std::vector<Eigen::Vector2d> xs;
  for (const auto& p : x0) xs.push_back(p + Eigen::Vector2d(3, -2));
  xs[1] += Eigen::Vector2d(4, 4);  // 5.7 px from H e_t: fails th_e
  std::vector<std::vector<float>> srows = rows;
  srows[2].assign(D, 0.f);
  srows[2][30] = 1;  // matches no image keypoint: the teacher's match 2 finds no student image keypoint
  const nn::Features se = features(xs, unit_rows(srows));
  Tensor mask({200, 200});
  mask.fill(1);
  const Eigen::Vector2d m3 = x0[3] + Eigen::Vector2d(3, -2);
  mask[std::llround(m3.y()) * 200 + std::llround(m3.x())] = 0;  // match 3 lands off the event mask

  DistillLabelOptions o;
  const PseudoLabels l = pseudo_labels(te, se, image, H, mask, o, 7);
  EXPECT_EQ(l.teacher_matches, 24);
  EXPECT_EQ(l.student_matches, 23);
  EXPECT_EQ(l.kept_image, 23);
  EXPECT_EQ(l.kept_event, 22);
  EXPECT_EQ(l.kept_mask, 21);
  ASSERT_TRUE(l.f_success);
  ASSERT_EQ(l.points.size(), 21u);
  for (size_t k = 0; k < l.points.size(); ++k) {
    const int i = l.image_index[k];
    EXPECT_NE(i, 1);
    EXPECT_NE(i, 2);
    EXPECT_NE(i, 3);
    EXPECT_NEAR((l.points[k] - (x0[static_cast<size_t>(i)] + Eigen::Vector2d(3, -2))).norm(), 0, 1e-4);
    const double want = std::exp(-geometry::sampson_distance(F, x0[static_cast<size_t>(i)], x1[static_cast<size_t>(i)]));
    if (i == outlier) {
      EXPECT_LT(l.confidence[k], 0.1);
      EXPECT_NEAR(l.confidence[k], want, 2e-3);
    } else {
      EXPECT_GT(l.confidence[k], 0.99);
    }
  }
  // The ablations' confidences: none = 1; descriptor = the teacher's match similarity (1 here).
  o.confidence = DistillConfidence::kNone;
  const PseudoLabels ln = pseudo_labels(te, se, image, H, mask, o, 7);
  ASSERT_EQ(ln.points.size(), 21u);
  for (double c : ln.confidence) EXPECT_EQ(c, 1.0);
  EXPECT_FALSE(ln.f_success);  // no RANSAC without the epipolar confidence
  o.confidence = DistillConfidence::kDescriptor;
  for (double c : pseudo_labels(te, se, image, H, mask, o, 7).confidence) EXPECT_NEAR(c, 1.0, 1e-6);
  // Looser thresholds keep what th_e dropped; th_i = 0 still keeps exact image keypoints.
  o.confidence = DistillConfidence::kEpipolar;
  o.th_e = 6;
  EXPECT_EQ(pseudo_labels(te, se, image, H, mask, o, 7).kept_event, 23);
  o.th_i = 0;
  EXPECT_EQ(pseudo_labels(te, se, image, H, mask, o, 7).kept_image, 23);
  o.th_i = -1;
  EXPECT_THROW(pseudo_labels(te, se, image, H, mask, o, 7), Error);
  EXPECT_THROW(distill_confidence_from_name("similarity"), Error);
}

// One label by hand: uniform logits give the score 1/65 everywhere; a constant descriptor map e0
// samples to e0; the positive is e0 (term 0), the hard negative (e0 + e1)/sqrt 2 (hinge 0.7071 - 0.2).
template <class T>
void hand_loss() {
  const nn::Features im = features({{3, 3}, {9, 9}}, unit_rows({{1, 0, 0, 0}, {1, 1, 0, 0}}));
  const_cast<Tensor&>(im.kp.scores)[0] = 0.5f;
  TensorT<T> lg({1, 65, 2, 2}), ds({1, 4, 2, 2});
  for (int64_t i = 0; i < 4; ++i) ds[i] = T(2);  // channel 0: raw value 2 (normalised to 1)
  PseudoLabels l;
  l.points = {{7, 6}};
  l.image_index = {0};
  l.confidence = {0.5};
  const ag::VarT<T> x(lg, true), d(ds, true);
  const DistillLossT<T> r = distill_loss(x, d, {l}, {&im}, 0.2);
  const double want = 0.5 * (0.5 - 1.0 / 65 + (std::sqrt(0.5) - 0.2));
  EXPECT_NEAR(static_cast<double>(r.total.value()[0]), want, 1e-6);
  EXPECT_NEAR(r.score, 0.5 * (0.5 - 1.0 / 65), 1e-6);
  EXPECT_NEAR(r.desc, 0.5 * (std::sqrt(0.5) - 0.2), 1e-6);
  EXPECT_EQ(r.labels, 1);
  // No label: a zero loss without a gradient path.
  const DistillLossT<T> z = distill_loss(x, d, {PseudoLabels{}}, {&im}, 0.2);
  EXPECT_EQ(z.labels, 0);
  EXPECT_EQ(static_cast<double>(z.total.value()[0]), 0.0);
}

TEST(DistillLoss, HandComputed) {
  hand_loss<float>();
  hand_loss<double>();
}

TEST(DistillLoss, GradcheckDouble) {
  Rng rng(5);
  std::vector<std::vector<float>> rows;
  for (int i = 0; i < 5; ++i) {
    std::vector<float> r(6);
    for (auto& v : r) v = static_cast<float>(rng.uniform() * 2 - 1);
    rows.push_back(r);
  }
  nn::Features im = features({{1, 1}, {2, 2}, {3, 3}, {4, 4}, {5, 5}}, unit_rows(rows));
  for (int i = 0; i < 5; ++i) im.kp.scores[i] = static_cast<float>(0.6 + 0.05 * i);  // above any softmax share: |.| smooth
  std::vector<PseudoLabels> labels(2);
  labels[0].points = {{4.3, 5.1}, {10.7, 3.2}, {13.1, 12.4}};
  labels[0].image_index = {0, 3, 4};
  labels[0].confidence = {0.9, 0.4, 0.7};
  labels[1].points = {{6.6, 9.9}};
  labels[1].image_index = {2};
  labels[1].confidence = {0.8};
  const std::vector<const nn::Features*> image = {&im, &im};
  // margin -1: every hinge is active, so the check never sits on the max(0, .) kink.
  EXPECT_TRUE(test::gradcheck(
      [&](auto& v) { return distill_loss(v[0], v[1], labels, image, -1.0).total; },
      {test::random_tensor<double>({2, 65, 2, 2}, rng), test::random_tensor<double>({2, 6, 2, 2}, rng)}, 1e-6, 80));
}

namespace {
// An MVSEC-layout sequence: W x H frames every 40 ms from 50 ms, events every 2 ms from 0.
void write_mvsec(const std::string& stem, int W, int H, int frames) {
  events::MvsecFrames f;
  f.width = W, f.height = H;
  for (int k = 0; k < frames; ++k) {
    f.image_ts.push_back(0.05 + 0.04 * k);
    for (int i = 0; i < W * H; ++i) f.images.push_back(static_cast<uint8_t>((i * 13 + k) % 256));
  }
  f.pose_ts = {0.0, 1.0};
  f.poses.assign(2, {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1});
  events::EventStream ev;
  ev.width = W, ev.height = H;
  for (int k = 0; k < 150; ++k) ev.push(static_cast<uint16_t>(k % W), static_cast<uint16_t>(k % H), 2000LL * k, k % 2 ? 1 : -1);
  events::write_mvsec_hdf5(stem + "_data.hdf5", stem + "_gt.hdf5", ev, f, 0);
}

SimulateOptions tiny_tumvie(uint64_t seed) {
  SimulateOptions o;
  o.rig = RigKind::kTumVie;
  o.seconds = 0.3;  // 7 frames at 20 Hz
  o.textures = {"baboon.jpg", "fruits.jpg", "board.jpg"};
  o.frame_scale = o.event_scale = 0.25;  // frames 256x256, events 320x180
  o.event_window_us = 20'000;
  o.tasks_per_group = 1;
  o.task_offset_frames = 1;
  o.progress = false;
  o.seed = seed;
  return o;
}
}  // namespace

TEST(TargetSequences, MvsecLayoutSlicesGapsAndErrors) {
  const std::string root = tmpdir("mvsec");
  write_mvsec(root + "/a", 24, 16, 6);  // frames at 50 .. 250 ms
  TargetDataOptions o;
  o.window_us = 60'000;
  o.max_gap = 2;
  o.progress = false;
  const TargetSequences data({root}, o);
  EXPECT_EQ(data.size(), 5u);  // frame 0 (50 ms) lacks 60 ms of events
  EXPECT_EQ(data.event_width(0), 24);
  EXPECT_EQ(data.event_height(0), 16);
  Rng rng(3);
  std::set<int64_t> gaps;
  for (int it = 0; it < 200; ++it) {
    const TargetSample s = data.sample(static_cast<size_t>(it % 5), rng);
    EXPECT_NE(s.frame, s.event_frame);
    EXPECT_LE(std::abs(s.frame - s.event_frame), 2);
    EXPECT_TRUE(s.frame >= 0 && s.frame < 6);
    gaps.insert(s.frame - s.event_frame);
  }
  EXPECT_EQ(gaps, (std::set<int64_t>{-2, -1, 1, 2}));
  // Slice 0 ends at frame 1 (90 ms): the events of [30, 90) ms, one every 2 ms.
  TargetSample s;
  s.sequence = 0, s.event_frame = 1, s.frame = 2;
  const events::EventStream ev = data.events(s);
  ASSERT_EQ(ev.size(), 30u);
  EXPECT_EQ(ev.t.front(), 30'000);
  EXPECT_EQ(ev.t.back(), 88'000);
  // Every slice (its range found at indexing) holds the events the window seek reads.
  for (int64_t k = 1; k < 6; ++k) {
    s.event_frame = k;
    const int64_t t = 50'000 + 40'000 * k;
    EXPECT_EQ(data.events(s).t, events::read_hdf5_window(root + "/a_data.hdf5", t - 60'000, t).t) << "frame " << k;
  }
  const cv::Mat f = data.frame(0, 2);
  EXPECT_EQ(f.cols, 24);
  EXPECT_EQ(f.at<uint8_t>(0, 1), (13 + 2) % 256);
  EXPECT_THROW(data.frame(0, 6), Error);
  // A root that links to the recordings (reused without copying them) reads the same slices.
  const std::string linked = tmpdir("linked");
  fs::create_directory_symlink(root, linked + "/seq");
  const TargetSequences via_link({linked}, o);
  ASSERT_EQ(via_link.size(), data.size());
  EXPECT_EQ(via_link.events(s).t, data.events(s).t);
  fs::remove_all(linked);
  const std::string empty = tmpdir("empty");
  EXPECT_THROW(TargetSequences({empty}, o), Error);
  o.max_gap = 0;
  EXPECT_THROW(TargetSequences({root}, o), Error);
  fs::remove_all(root);
  fs::remove_all(empty);
}

namespace {
struct TinyTarget {
  std::string root;
  TinyTarget() {
    root = tmpdir("target");
    simulate_dataset(tiny_tumvie(21), root + "/data");
  }
  ~TinyTarget() { fs::remove_all(root); }
  nlohmann::ordered_json config(const std::string& data) const {
    nlohmann::ordered_json c = distill_config_defaults();
    c["batch"] = 2;
    c["steps"] = 3;
    c["data"]["roots"] = {data};
    c["data"]["crop"] = {96, 128};
    c["labels"]["th_i"] = 1000.0;  // a random network matches little: keep every teacher match the
    c["labels"]["th_e"] = 1000.0;  // student can pair, so the loss has labels and the weights move
    c["labels"]["confidence"] = "none";
    c["labels"]["top_k"] = 128;
    c["ema"]["momentum"] = 0.5;
    c["ema"]["start_step"] = 1;
    c["validation"]["tasks"] = root + "/data/tasks.json";
    c["validation"]["limit"] = 1;
    c["validate_every"] = 100;
    c["checkpoint_every"] = 1;
    c["log_every"] = 1;
    c["precision"] = "fp32";
    return c;
  }
  std::unique_ptr<DistillStage> stage(const nlohmann::ordered_json& c) const {
    Rng rng(11);
    auto sp = std::make_unique<nn::SuperPoint>(rng);
    nn::he_init(*sp, rng);
    nn::EventBranchOptions eo;
    auto eb = std::make_unique<nn::EventBranch>(eo, rng);
    return std::make_unique<DistillStage>(c, std::move(eb), std::move(sp), nlohmann::ordered_json::object());
  }
};

std::map<std::string, std::vector<float>> checkpoint_tensors(const std::string& path) {
  const SafeTensors st = SafeTensors::load(path);
  std::map<std::string, std::vector<float>> out;
  for (const std::string& k : st.names()) {
    if (k.rfind("model.", 0) != 0 && k.rfind("ema.", 0) != 0 && k.rfind("optim.", 0) != 0) continue;
    if (st.entry(k).dtype != DType::kF32) continue;
    const Tensor t = st.get(k);
    out[k] = std::vector<float>(t.data(), t.data() + t.numel());
  }
  return out;
}

TrainResult run_distill(DistillStage& s, const nlohmann::ordered_json& c, const std::string& run, int stop_after_rows = 0) {
  TrainerOptions o;
  o.run_dir = run;
  o.progress = false;
  int rows = 0;
  if (stop_after_rows > 0)
    o.on_log = [&](const std::string&) {
      if (++rows == stop_after_rows) stop_signal().store(15);
    };
  return run_training(s, c, o);
}
}  // namespace

TEST(DistillStage, PosesNeverEnterTrainingAndResumeIsExact) {
  if (!fs::is_directory(photo_directory())) GTEST_SKIP() << "photo directory " << photo_directory() << " missing";
  const TinyTarget tt;
  const std::string data = tt.root + "/data";
  const auto c = merge_config(distill_config_defaults(), tt.config(data), "test");
  auto s1 = tt.stage(c);
  EXPECT_EQ(s1->data().sequences(), 2);  // one sequence under calibrations A and B
  // Batches are pure functions of the step; a step yields finite losses with labels.
  {
    auto twin = tt.stage(c);
    const auto b1 = s1->make_batch(1), b2 = twin->make_batch(1);
    s1->model().train();
    twin->model().train();
    const std::vector<double> l1 = s1->train_step(*b1);
    // The samples' labels are computed in parallel: one thread gives the same step, bit for bit.
    set_num_threads(1);
    const std::vector<double> l2 = twin->train_step(*b2);
    set_num_threads(0);
    ASSERT_EQ(l1.size(), s1->loss_names().size());
    for (size_t i = 0; i < l1.size(); ++i) EXPECT_EQ(l1[i], l2[i]) << s1->loss_names()[i];
    EXPECT_GT(l1[3], 0) << "teacher matches";
    EXPECT_GT(l1[7], 0) << "labels";
    EXPECT_GT(l1[0], 0);
    EXPECT_TRUE(l1[10] > 0.3 && l1[10] <= 1) << "share of events the warp keeps " << l1[10];
  }
  s1 = tt.stage(c);
  const TrainResult r1 = run_distill(*s1, c, tt.root + "/run1");
  EXPECT_EQ(r1.end_step, 3);
  // The same recordings without poses, calibration or task lists: the same bytes.
  const std::string bare = tt.root + "/bare";
  fs::copy(data, bare, fs::copy_options::recursive);
  int removed = 0;
  for (auto it = fs::recursive_directory_iterator(bare); it != fs::recursive_directory_iterator(); ++it) {
    const std::string n = it->path().filename().string();
    if (n == "mocap_data.txt" || n == "tasks.json" || n == "calibration.txt" || n.rfind("camera-calibration", 0) == 0 ||
        n == "dataset.json")
      ++removed;
  }
  for (const std::string n : {"tasks.json", "dataset.json", "camera-calibrationA.json", "camera-calibrationB.json"})
    fs::remove(bare + "/" + n);
  for (const auto& e : fs::directory_iterator(bare))
    if (e.is_directory()) {
      fs::remove(e.path() / "mocap_data.txt");
      fs::remove(e.path() / "calibration.txt");
    }
  EXPECT_GE(removed, 6);
  auto c2 = c;
  c2["data"]["roots"] = {bare};
  c2["validation"]["tasks"] = "";  // and no held-out set: validation never touches the training state
  auto s2 = tt.stage(c2);
  EXPECT_FALSE(s2->validates());
  EXPECT_THROW(s2->validate(), Error);
  run_distill(*s2, c2, tt.root + "/run2");
  const auto w1 = checkpoint_tensors(tt.root + "/run1/checkpoint.safetensors");
  const auto w2 = checkpoint_tensors(tt.root + "/run2/checkpoint.safetensors");
  ASSERT_FALSE(w1.empty());
  EXPECT_EQ(w1, w2);
  EXPECT_TRUE(fs::exists(tt.root + "/run1/best.safetensors"));
  EXPECT_FALSE(fs::exists(tt.root + "/run2/best.safetensors")) << "no validation, no best";
  {  // final.safetensors: the student at the last step, in both runs
    const SafeTensors f = SafeTensors::load(tt.root + "/run2/final.safetensors");
    size_t n = 0;
    for (const std::string& k : f.names()) {
      if (f.entry(k).dtype != DType::kF32) continue;
      const Tensor t = f.get(k);
      ASSERT_TRUE(w2.count("model." + k)) << k;
      EXPECT_EQ(std::vector<float>(t.data(), t.data() + t.numel()), w2.at("model." + k)) << k;
      ++n;
    }
    EXPECT_GT(n, 10u);
    EXPECT_EQ(SafeTensors::load(tt.root + "/run1/final.safetensors").entry(f.names()[0]).bytes, f.entry(f.names()[0]).bytes);
  }
  // The EMA teacher moved (start_step 1, momentum 0.5) and differs from the student.
  size_t differ = 0;
  for (const auto& [k, v] : w1)
    if (k.rfind("ema.", 0) == 0 && w1.count("model." + k.substr(4)) && w1.at("model." + k.substr(4)) != v) ++differ;
  EXPECT_GT(differ, 0u);
  // Interrupted after the first step, resumed: the bytes of the uninterrupted run.
  auto s3 = tt.stage(c);
  const TrainResult a = run_distill(*s3, c, tt.root + "/run3", 1);
  EXPECT_TRUE(a.interrupted);
  EXPECT_EQ(a.end_step, 1);
  EXPECT_FALSE(fs::exists(tt.root + "/run3/final.safetensors")) << "an interrupted run has no final weights";
  auto s4 = tt.stage(c);
  const TrainResult b = run_distill(*s4, c, tt.root + "/run3");
  EXPECT_EQ(b.start_step, 1);
  EXPECT_EQ(b.end_step, 3);
  EXPECT_EQ(checkpoint_tensors(tt.root + "/run3/checkpoint.safetensors"), w1);
}

TEST(DistillStage, ConfigErrorsNameTheKey) {
  if (!fs::is_directory(photo_directory())) GTEST_SKIP() << "photo directory " << photo_directory() << " missing";
  const TinyTarget tt;
  const std::string data = tt.root + "/data";
  auto expect_error = [&](const std::string& key, const nlohmann::json& value, const std::string& text) {
    auto c = merge_config(distill_config_defaults(), tt.config(data), "test");
    nlohmann::ordered_json* at = &c;
    std::stringstream ks(key);
    std::vector<std::string> parts;
    for (std::string p; std::getline(ks, p, '.');) parts.push_back(p);
    for (size_t i = 0; i + 1 < parts.size(); ++i) at = &(*at)[parts[i]];
    (*at)[parts.back()] = value;
    try {
      tt.stage(c);
      ADD_FAILURE() << key << " = " << value.dump() << " was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
    }
  };
  expect_error("data.crop", nlohmann::json::array({200, 128}), "data.crop");  // taller than the 180-row sensor
  expect_error("data.crop", nlohmann::json::array({90, 128}), "multiples of 8");
  expect_error("data.frame_gap", nlohmann::json::array({0, 2}), "min_gap");
  expect_error("labels.confidence", "similarity", "labels.confidence");
  expect_error("data.roots", nlohmann::json::array(), "data.roots");
  expect_error("validation.tasks", tt.root + "/nowhere/tasks.json", "validation.tasks");  // "" is allowed: no validation
  expect_error("model.bins", 8, "model.bins");
}
