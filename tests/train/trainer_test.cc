// The shared trainer: config checking, exact resume after a stop, refusal of a different config;
// MagicPoint's pieces (synthetic shapes, labels, warps, detection figures).
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <opencv2/core.hpp>

#include "autograd/ops.h"
#include "core/error.h"
#include "tests/common/train_log.h"
#include "core/file_io.h"
#include "core/safetensors.h"
#include "train/config.h"
#include "train/magicpoint.h"
#include "train/synthetic_shapes.h"
#include "train/trainer.h"

using namespace evn;
using namespace evn::train;
using json = nlohmann::ordered_json;
namespace fs = std::filesystem;

namespace {

std::string tmpdir(const std::string& tag) {
  const fs::path d = fs::temp_directory_path() / ("evn_trainer_" + tag + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  return d.string();
}

json tiny_magicpoint() {
  json user = json::parse(R"({"steps": 8, "batch": 2, "log_every": 1, "checkpoint_every": 3, "validate_every": 4,
    "optimizer": {"warmup_steps": 1}, "data": {"height": 32, "width": 32}, "validation": {"samples": 3}})");
  return merge_config(magicpoint_config_defaults(), user, "test");
}

void expect_same_tensors(const std::string& a, const std::string& b, const std::string& prefix) {
  const SafeTensors x = SafeTensors::load(a), y = SafeTensors::load(b);
  int n = 0;
  for (const std::string& k : x.names()) {
    if (k.rfind(prefix, 0) != 0) continue;
    ASSERT_TRUE(y.has(k)) << k;
    EXPECT_EQ(x.entry(k).bytes, y.entry(k).bytes) << k << " differs";
    ++n;
  }
  EXPECT_GT(n, 0) << "no tensors under " << prefix;
}

}  // namespace

TEST(TrainConfig, UnknownKeysWrongTypesAndFractionsAreErrors) {
  const json d = magicpoint_config_defaults();
  auto msg = [&](const char* user) {
    try {
      merge_config(d, json::parse(user), "c.json");
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(msg(R"({"data": {"heigth": 64}})").find("unknown key 'data.heigth'"), std::string::npos);
  EXPECT_NE(msg(R"({"data": {"heigth": 64}})").find("c.json"), std::string::npos);
  EXPECT_NE(msg(R"({"batch": "32"})").find("'batch' must be a number"), std::string::npos);
  EXPECT_NE(msg(R"({"batch": 2.5})").find("whole number"), std::string::npos);
  EXPECT_NE(msg(R"({"optimizer": 1})").find("'optimizer' must be an object"), std::string::npos);
  const json m = merge_config(d, json::parse(R"({"batch": 4.0, "optimizer": {"lr": 2}})"), "c.json");
  EXPECT_EQ(m["batch"].get<int64_t>(), 4);
  EXPECT_EQ(m["optimizer"]["lr"].get<double>(), 2.0);
  EXPECT_EQ(m["optimizer"]["beta1"].get<double>(), 0.9);  // defaults kept
  const auto diff = config_differences(d, m);
  EXPECT_EQ(diff, (std::vector<std::string>{"batch", "optimizer.lr"}));
}

// `memory` sets the activation memory for the run only; a run directory made before the key
// existed resumes as "fast", and a lean config on it is refused by name; a bad value is named.
TEST(Trainer, MemoryKeyHoldsForTheRunAndOldRunDirectoriesResume) {
  json cfg = tiny_magicpoint();
  cfg["steps"] = 2;
  cfg["validate_every"] = 2;
  const std::string dir = tmpdir("memory");
  TrainerOptions o;
  o.run_dir = dir;
  o.progress = false;
  std::vector<ag::ActivationMemory> seen;
  o.on_log = [&](const std::string&) { seen.push_back(ag::activation_memory()); };
  json lean = cfg;
  lean["memory"] = "lean";
  {
    MagicPointStage s(lean);
    run_training(s, lean, o);
  }
  ASSERT_FALSE(seen.empty());
  for (ag::ActivationMemory m : seen) EXPECT_EQ(m, ag::ActivationMemory::kLean);
  EXPECT_EQ(ag::activation_memory(), ag::ActivationMemory::kFast) << "the run restores the process's setting";
  EXPECT_EQ(read_json_file(dir + "/config.json").at("memory"), "lean");
  fs::remove_all(dir);
  {
    MagicPointStage s(cfg);
    run_training(s, cfg, o);
  }
  json old = read_json_file(dir + "/config.json");  // as a run from before the key wrote it
  old.erase("memory");
  const std::string text = old.dump(2);
  write_file_atomic(dir + "/config.json", text.data(), text.size());
  {
    MagicPointStage s(cfg);
    EXPECT_EQ(run_training(s, cfg, o).end_step, 2);
  }
  write_file_atomic(dir + "/config.json", text.data(), text.size());
  MagicPointStage s(lean);
  try {
    run_training(s, lean, o);
    ADD_FAILURE() << "a lean config on a fast run must be refused";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("differs in: memory"), std::string::npos) << e.what();
  }
  json bad = cfg;
  bad["memory"] = "tiny";
  fs::remove_all(dir);
  MagicPointStage s3(bad);
  try {
    run_training(s3, bad, o);
    ADD_FAILURE() << "memory 'tiny' must be refused";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'tiny' is not one of: fast, lean"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

// validate_initial: the initial weights are validated before step 1 (log row 0, empty loss cells),
// and best.safetensors is whichever validated model scored highest, the initial one included.
TEST(Trainer, ValidateInitialLogsStepZeroAndCompetesForBest) {
  json cfg = tiny_magicpoint();
  cfg["validate_initial"] = true;
  const std::string dir = tmpdir("initial");
  TrainerOptions o;
  o.run_dir = dir;
  o.progress = false;
  double initial_figure = 0;
  {
    MagicPointStage fresh(cfg);  // the figure the step-0 validation must log
    fresh.model().set_precision(effective_precision(parse_precision(cfg.at("precision").get<std::string>(), "precision")));
    initial_figure = fresh.validate()[0];
    fresh.model().save(dir + ".initial.safetensors", {});
  }
  {
    MagicPointStage s(cfg);
    run_training(s, cfg, o);
  }
  std::stringstream in(test::file_text(dir + "/log.csv"));
  std::string line;
  std::getline(in, line);
  std::vector<std::pair<long, double>> validated;  // (step, first validation figure)
  const size_t first_val = 3 + MagicPointStage(cfg).loss_names().size();  // step, losses, lr, samples_per_s
  while (std::getline(in, line)) {
    std::vector<std::string> v;
    std::stringstream ls(line);
    std::string c;
    while (std::getline(ls, c, ',')) v.push_back(c);
    ASSERT_GT(v.size(), first_val) << line;
    if (v[0] == "0") {
      for (size_t i = 1; i < first_val; ++i) EXPECT_TRUE(v[i].empty()) << "step 0 has no losses: " << line;
      EXPECT_TRUE(validated.empty()) << "step 0 is the first row, once";
    }
    if (!v[first_val].empty()) validated.emplace_back(std::stol(v[0]), std::stod(v[first_val]));
  }
  ASSERT_EQ(validated.size(), 3u) << "steps 0, 4 and 8";
  EXPECT_EQ(validated[0].first, 0);
  EXPECT_NEAR(validated[0].second, initial_figure, 1e-5 * (1 + std::abs(initial_figure)));
  auto best = validated.begin();  // the earliest of the highest, as the trainer's strict '>'
  for (auto it = validated.begin(); it != validated.end(); ++it)
    if (it->second > best->second) best = it;
  const json recipe = json::parse(SafeTensors::load(dir + "/best.safetensors").metadata().at("recipe"));
  EXPECT_EQ(recipe.at("step").get<long>(), best->first);
  if (best->first == 0) expect_same_tensors(dir + "/best.safetensors", dir + ".initial.safetensors", "");
  fs::remove_all(dir);
  fs::remove(dir + ".initial.safetensors");
}

TEST(Trainer, StopAndResumeEndsOnTheUninterruptedBytes) {
  const json cfg = tiny_magicpoint();
  const std::string a = tmpdir("whole"), b = tmpdir("stopped");
  {
    MagicPointStage s(cfg);
    TrainerOptions o;
    o.run_dir = a;
    o.progress = false;
    const TrainResult r = run_training(s, cfg, o);
    EXPECT_EQ(r.end_step, 8);
    EXPECT_FALSE(r.interrupted);
  }
  for (int stop_at : {2, 5}) {  // stop twice (as SIGINT does), resume each time
    MagicPointStage s(cfg);
    TrainerOptions o;
    o.run_dir = b;
    o.progress = false;
    int rows = 0;
    o.on_log = [&](const std::string&) {
      if (++rows + (stop_at == 5 ? 2 : 0) == stop_at) stop_signal().store(15);
    };
    const TrainResult r = run_training(s, cfg, o);
    EXPECT_TRUE(r.interrupted);
    EXPECT_EQ(r.end_step, stop_at);
    EXPECT_FALSE(fs::exists(b + "/final.safetensors")) << "an interrupted run has no final weights";
  }
  MagicPointStage s(cfg);
  TrainerOptions o;
  o.run_dir = b;
  o.progress = false;
  const TrainResult r = run_training(s, cfg, o);
  EXPECT_EQ(r.start_step, 5);
  EXPECT_EQ(r.end_step, 8);
  expect_same_tensors(a + "/checkpoint.safetensors", b + "/checkpoint.safetensors", "model.");
  expect_same_tensors(a + "/checkpoint.safetensors", b + "/checkpoint.safetensors", "optim.");
  expect_same_tensors(a + "/best.safetensors", b + "/best.safetensors", "conv");
  expect_same_tensors(a + "/final.safetensors", b + "/final.safetensors", "conv");
  {  // final.safetensors holds the model at the last step: the checkpoint's model.* tensors
    const SafeTensors f = SafeTensors::load(a + "/final.safetensors"), ck = SafeTensors::load(a + "/checkpoint.safetensors");
    ASSERT_FALSE(f.names().empty());
    for (const std::string& k : f.names()) {
      ASSERT_TRUE(ck.has("model." + k)) << k;
      EXPECT_EQ(f.entry(k).bytes, ck.entry("model." + k).bytes) << k;
    }
    EXPECT_NE(f.metadata().at("recipe").find("\"step\":8"), std::string::npos) << f.metadata().at("recipe");
  }
  EXPECT_EQ(test::log_values(a + "/log.csv"), test::log_values(b + "/log.csv"));
  // config.json holds every default.
  EXPECT_EQ(read_json_file(a + "/config.json"), cfg);
  // A different config on the same run directory is refused, naming the keys; --force-new starts over.
  json other = cfg;
  other["optimizer"]["lr"] = 5e-4;
  other["batch"] = 3;
  MagicPointStage s2(other);
  try {
    run_training(s2, other, o);
    FAIL() << "a different config was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("batch, optimizer.lr"), std::string::npos) << e.what();
  }
  o.force_new = true;
  EXPECT_EQ(run_training(s2, other, o).start_step, 0);
  {  // another process (here: a lock held by this one) on the directory: refused, naming it
    const DirLock held(b);
    try {
      run_training(s2, other, o);
      FAIL() << "a locked run directory was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("in use by another process"), std::string::npos) << e.what();
    }
  }
  fs::remove_all(a);
  fs::remove_all(b);
}

TEST(SyntheticShapes, SameSeedAndIndexSameBytesAndLabelsLieOnCorners) {
  ShapesOptions o;
  o.noise_sigma_max = 0;
  o.blur_sigma_max = 0;
  int corners = 0, checked = 0;
  for (uint64_t i = 0; i < 60; ++i) {
    const ShapesSample a = draw_shapes(o, 7, i), b = draw_shapes(o, 7, i);
    ASSERT_EQ(cv::norm(a.image, b.image, cv::NORM_INF), 0.0);
    ASSERT_EQ(a.points.size(), b.points.size());
    for (const auto& p : a.points) {
      ASSERT_GE(p.x(), 0);
      ASSERT_LE(p.x(), o.width - 1);
      // A corner or junction has intensity change in two directions: the structure tensor's smaller
      // eigenvalue over a 5x5 window around it is well above the flat-background level.
      const int x = static_cast<int>(std::lround(p.x())), y = static_cast<int>(std::lround(p.y()));
      if (x < 3 || y < 3 || x > o.width - 4 || y > o.height - 4) continue;
      double sxx = 0, syy = 0, sxy = 0;
      for (int dy = -2; dy <= 2; ++dy)
        for (int dx = -2; dx <= 2; ++dx) {
          const double gx = a.image.at<uint8_t>(y + dy, x + dx + 1) - a.image.at<uint8_t>(y + dy, x + dx - 1);
          const double gy = a.image.at<uint8_t>(y + dy + 1, x + dx) - a.image.at<uint8_t>(y + dy - 1, x + dx);
          sxx += gx * gx, syy += gy * gy, sxy += gx * gy;
        }
      const double lmin = 0.5 * (sxx + syy - std::sqrt((sxx - syy) * (sxx - syy) + 4 * sxy * sxy));
      ++checked;
      corners += lmin > 200;
    }
  }
  ASSERT_GT(checked, 100);
  EXPECT_GT(corners, 0.8 * checked) << corners << " of " << checked << " labels have two-direction structure";
  // Different indices differ.
  EXPECT_GT(cv::norm(draw_shapes(o, 7, 0).image, draw_shapes(o, 7, 1).image, cv::NORM_INF), 0.0);
}

TEST(MagicPoint, CellLabelsWarpsAndDetectionFigures) {
  // Labels: pixel (x, y) -> cell (y/8, x/8), class 8 (y%8) + x%8; empty cells are the dustbin.
  DetectorSample s;
  s.points = {{3, 2}, {17.4, 9.6}};
  s.valid.assign(16 * 24, 1);
  s.valid[0] = 0;  // cell (0, 0) loses a pixel: invalid
  std::vector<int> labels;
  std::vector<uint8_t> valid;
  Rng rng(1);
  cell_labels(s, 16, 24, rng, &labels, &valid);
  ASSERT_EQ(labels.size(), 6u);
  EXPECT_EQ(labels[0], 8 * 2 + 3);
  EXPECT_EQ(labels[3 + 2], 8 * 2 + 1);  // (17, 10) -> cell (1, 2), (y%8, x%8) = (2, 1)
  EXPECT_EQ(labels[1], 64);
  EXPECT_EQ(valid[0], 0);
  EXPECT_EQ(valid[1], 1);
  // A pure translation by (5, 3): points move with it and the uncovered band is invalid.
  cv::Mat img(40, 48, CV_8UC1, cv::Scalar(100));
  Eigen::Matrix3d H = Eigen::Matrix3d::Identity();
  H(0, 2) = 5;
  H(1, 2) = 3;
  const DetectorSample w = warp_sample(img, {{10, 10}, {46, 20}}, H, 0);
  ASSERT_EQ(w.points.size(), 1u);  // (51, 23) leaves the image
  EXPECT_NEAR(w.points[0].x(), 15, 1e-9);
  EXPECT_NEAR(w.points[0].y(), 13, 1e-9);
  EXPECT_EQ(w.valid[2 * 48 + 20], 0);
  EXPECT_EQ(w.valid[20 * 48 + 20], 1);
  // Detection figures on a hand-worked case: truth {A, B}; detections A' (0.9, correct), C (0.8,
  // wrong), B' (0.1, correct). AP = (1/1 + 2/3) / 2; at threshold 0.5: precision 1/2, recall 1/2.
  const std::vector<std::vector<ScoredPoint>> det = {{{{10, 10.5}, 0.9}, {{40, 40}, 0.8}, {{20, 21}, 0.1}}};
  const std::vector<std::vector<Eigen::Vector2d>> truth = {{{10, 10}, {20, 20}}};
  const DetectionFigures f = detection_figures(det, truth, 2.0, 0.5);
  EXPECT_NEAR(f.average_precision, (1.0 + 2.0 / 3.0) / 2, 1e-12);
  EXPECT_NEAR(f.precision, 0.5, 1e-12);
  EXPECT_NEAR(f.recall, 0.5, 1e-12);
  // Two detections on one truth point: only the first counts.
  const DetectionFigures g = detection_figures({{{{10, 10}, 0.9}, {{10.5, 10}, 0.8}}}, {{{10, 10}}}, 2.0, 0.0);
  EXPECT_NEAR(g.precision, 0.5, 1e-12);
  EXPECT_NEAR(g.recall, 1.0, 1e-12);
}

// The detector loss and its gradients are wired right: MagicPoint fits one fixed batch, far below
// the dustbin-only predictor's cross-entropy.
TEST(MagicPoint, FitsOneBatch) {
  json user = json::parse(R"({"batch": 4, "precision": "fp32", "data": {"height": 48, "width": 64,
    "photometric": {"enabled": false}}, "validation": {"samples": 1}})");
  const json cfg = merge_config(magicpoint_config_defaults(), user, "test");
  MagicPointStage s(cfg);
  const auto batch = s.make_batch(0);
  AdamOptions ao;
  ao.lr = 1e-3;
  Adam opt(s.model().trainable_parameters(), ao);
  double first = 0, last = 0;
  for (int i = 0; i < 80; ++i) {
    opt.zero_grad();
    last = s.train_step(*batch)[0];
    if (i == 0) first = last;
    opt.step();
  }
  std::printf("MagicPoint on one batch: loss %.4f -> %.4f\n", first, last);
  EXPECT_LT(last, 0.05) << "from " << first;
}
