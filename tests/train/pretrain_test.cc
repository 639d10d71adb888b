// Stage-1 pretraining: the aligned-pair reader on hand-written MVSEC-layout files (windows, the
// history rule, the Laplacian filter), the synchronized augmentation against its definition, and
// the stage end to end on a tiny corpus (deterministic batches, a loss that learns a fixed batch,
// a validation that runs the pose pipeline).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "events/hdf5_events.h"
#include "nn/layers.h"
#include "train/aligned_pairs.h"
#include "train/config.h"
#include "train/pretrain_stage.h"
#include "train/simulate.h"
#include "tests/common/aedat4_writer.h"

using namespace evn;
using namespace evn::train;
namespace fs = std::filesystem;

namespace {

std::string tmpdir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("evn_pretrain_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

// A W x H sequence: frames every 40 ms from t = 0.05 s (frame k flat grey when flat[k], else a
// checkerboard of 2x2 squares), one event per 5 ms from t = 0 at pixel ((k * 7) % W, (k * 3) % H).
void write_pairs_sequence(const std::string& file_stem, int W, int H, const std::vector<bool>& flat, int events = 60) {
  events::MvsecFrames f;
  f.width = W, f.height = H;
  for (size_t k = 0; k < flat.size(); ++k) {
    f.image_ts.push_back(0.05 + 0.04 * static_cast<double>(k));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        f.images.push_back(flat[k] ? 128 : (((x / 2) + (y / 2)) % 2 ? 230 : 20));
  }
  f.pose_ts = {0.0, 1.0};
  f.poses.assign(2, {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1});
  events::EventStream ev;
  ev.width = W, ev.height = H;
  for (int k = 0; k < events; ++k)
    ev.push(static_cast<uint16_t>((k * 7) % W), static_cast<uint16_t>((k * 3) % H), 5000LL * k, k % 2 ? 1 : -1);
  events::write_mvsec_hdf5(file_stem + "_data.hdf5", file_stem + "_gt.hdf5", ev, f, 0);
}

}  // namespace

TEST(AlignedPairs, LaplacianVarianceByHand) {
  cv::Mat flat(16, 16, CV_8UC1, cv::Scalar(77));
  EXPECT_EQ(laplacian_variance(flat), 0.0);
  // A one-pixel checkerboard of 0 / 255: every 4-neighbour differs (also across the reflected
  // border), so the Laplacian is +-4 x 255 everywhere with mean 0: variance 1020^2.
  cv::Mat cb(16, 16, CV_8UC1);
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 16; ++x) cb.at<uint8_t>(y, x) = (x + y) % 2 ? 255 : 0;
  EXPECT_NEAR(laplacian_variance(cb), 1020.0 * 1020.0, 1e-6);
  EXPECT_THROW(laplacian_variance(cv::Mat(4, 4, CV_32FC1)), Error);
}

TEST(AlignedPairs, WindowsHistoryAndFilter) {
  const std::string root = tmpdir("pairs");
  fs::create_directories(root + "/a");
  // Frames at 50, 90, 130, 170, 210 ms; frame 2 flat. Events from t = 0 every 5 ms up to 295 ms.
  write_pairs_sequence(root + "/a/seq", 24, 16, {false, false, true, false, false});
  AlignedPairOptions o;
  o.window_us = 60'000;
  o.progress = false;
  const AlignedPairs pairs({root}, o);
  // Frame 0 (50 ms) lacks 60 ms of history; frame 2 is flat (variance 0 < 100).
  ASSERT_EQ(pairs.size(), 3u);
  EXPECT_EQ(pairs.summary().at("dropped_no_history").get<int>(), 1);
  EXPECT_EQ(pairs.summary().at("dropped_laplacian").get<int>(), 1);
  EXPECT_NEAR(pairs.summary().at("laplacian_dropped_fraction").get<double>(), 0.25, 1e-12);
  const AlignedPair p = pairs.load(1);  // frame 3, t = 170 ms
  EXPECT_EQ(p.sequence, "a/seq_data.hdf5");
  EXPECT_EQ(p.frame_index, 3);
  EXPECT_EQ(p.t_us, 170'000);
  EXPECT_EQ(p.frame.cols, 24);
  EXPECT_EQ(p.frame.rows, 16);
  EXPECT_EQ(p.frame.at<uint8_t>(0, 0), 20);
  // [110 ms, 170 ms): events 22 .. 33 (t = 5 ms k), the one at 170 ms excluded.
  ASSERT_EQ(p.events.size(), 12u);
  EXPECT_EQ(p.events.t.front(), 110'000);
  EXPECT_EQ(p.events.t.back(), 165'000);
  EXPECT_EQ(p.events.x.front(), (22 * 7) % 24);
  EXPECT_EQ(p.events.y.front(), (22 * 3) % 16);
  EXPECT_EQ(p.events.width, 24);
  // The filter off keeps the flat frame; a threshold above the checkerboard's variance drops all.
  o.laplacian_filter = false;
  EXPECT_EQ(AlignedPairs({root}, o).size(), 4u);
  o.laplacian_filter = true;
  o.laplacian_threshold = 1e9;
  EXPECT_THROW(AlignedPairs({root}, o), Error);
  EXPECT_THROW(AlignedPairs({root + "/nothing"}, o), Error);
  fs::create_directories(root + "/empty");
  EXPECT_THROW(AlignedPairs({root + "/empty"}, o), Error);
  fs::remove_all(root);
}

// COESOT's layout: <video>/<video>.aedat4 holding the DAVIS346's events and APS frames. The pair
// is each frame (at its Frame timestamp, BGR as grey) with the 100 ms of events before it.
TEST(AlignedPairs, CoesotAedat4Videos) {
  namespace a4 = evn::test::aedat4;
  const std::string root = tmpdir("coesot");
  const std::string video = "dvSave-2021_09_01_06_59_10";
  fs::create_directories(root + "/" + video + "/color_frames");
  const int W = 16, H = 8;
  std::string grey, flat, bgr;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const uint8_t v = ((x / 2 + y / 2) % 2) ? 230 : 20;
      grey.push_back(static_cast<char>(v));
      flat.push_back(static_cast<char>(128));
      bgr += std::string(3, static_cast<char>(v));
    }
  const int64_t T0 = 1630479550000000;  // absolute microseconds, as dv records them
  std::vector<a4::Ev> ev;
  for (int k = 0; k < 100; ++k) ev.push_back({T0 + 5000 * k, static_cast<int16_t>(k % W), static_cast<int16_t>(k % H), k % 2 == 0});
  const std::vector<a4::Ev> ev0(ev.begin(), ev.begin() + 50), ev1(ev.begin() + 50, ev.end());
  std::ofstream(root + "/" + video + "/" + video + ".aedat4", std::ios::binary) << a4::file(
      {{3, a4::event_packet(ev0)},
       {4, a4::frame_packet(T0 + 50'000, T0 + 45'000, T0 + 55'000, 0, W, H, grey)},     // 50 ms: no history
       {4, a4::frame_packet(T0 + 150'000, T0 + 145'000, T0 + 155'000, 16, W, H, bgr)},  // kept (BGR)
       {3, a4::event_packet(ev1)},
       {4, a4::frame_packet(T0 + 300'000, T0 + 295'000, T0 + 305'000, 0, W, H, flat)},  // filtered
       {4, a4::frame_packet(T0 + 400'000, T0 + 395'000, T0 + 405'000, 0, W, H, grey)}}, // kept
      W, H);
  AlignedPairOptions o;
  o.progress = false;
  const AlignedPairs pairs({root}, o);
  ASSERT_EQ(pairs.size(), 2u);
  EXPECT_EQ(pairs.summary().at("dropped_no_history").get<int>(), 1);
  EXPECT_EQ(pairs.summary().at("dropped_laplacian").get<int>(), 1);
  const AlignedPair p = pairs.load(0);
  EXPECT_EQ(p.sequence, video + "/" + video + ".aedat4");
  EXPECT_EQ(p.frame_index, 1);
  EXPECT_EQ(p.t_us, T0 + 150'000);
  ASSERT_EQ(p.frame.cols, W);
  EXPECT_EQ(p.frame.at<uint8_t>(0, 0), 20);   // grey of (20, 20, 20)
  EXPECT_EQ(p.frame.at<uint8_t>(0, 2), 230);
  // [T0 + 50 ms, T0 + 150 ms): events 10 .. 29.
  ASSERT_EQ(p.events.size(), 20u);
  EXPECT_EQ(p.events.t.front(), T0 + 50'000);
  EXPECT_EQ(p.events.t.back(), T0 + 145'000);
  EXPECT_EQ(p.events.width, W);
  const AlignedPair q = pairs.load(1);  // frame 3 at 400 ms: events 60 .. 79, across both packets' boundary
  EXPECT_EQ(q.events.size(), 20u);
  EXPECT_EQ(q.events.t.front(), T0 + 300'000);
  fs::remove_all(root);
}

TEST(PairAugmentation, CropFlipMatchesItsDefinition) {
  Tensor in({2, 5, 7});
  for (int64_t i = 0; i < in.numel(); ++i) in[i] = static_cast<float>(i);
  for (int fx = 0; fx < 2; ++fx)
    for (int fy = 0; fy < 2; ++fy) {
      const PairAugmentation a{2, 1, fx == 1, fy == 1};
      const Tensor out = crop_flip(in, a, 4);
      ASSERT_EQ(out.shape(), Shape({2, 4, 4}));
      for (int c = 0; c < 2; ++c)
        for (int y = 0; y < 4; ++y)
          for (int x = 0; x < 4; ++x) {
            const int sy = 1 + (fy ? 3 - y : y), sx = 2 + (fx ? 3 - x : x);
            EXPECT_EQ(out[(c * 4 + y) * 4 + x], in[(c * 5 + sy) * 7 + sx]);
          }
    }
  EXPECT_THROW(crop_flip(in, PairAugmentation{4, 0, false, false}, 4), Error);
  // Flips are independent fair coins; offsets cover the whole range.
  Rng rng(3);
  int fx = 0, fy = 0, both = 0, x_max = 0, y_max = 0;
  for (int i = 0; i < 4000; ++i) {
    const PairAugmentation a = sample_pair_augmentation(10, 8, 4, true, rng);
    fx += a.flip_x, fy += a.flip_y, both += a.flip_x && a.flip_y;
    x_max = std::max(x_max, a.x0), y_max = std::max(y_max, a.y0);
    ASSERT_TRUE(a.x0 >= 0 && a.x0 <= 6 && a.y0 >= 0 && a.y0 <= 4);
  }
  EXPECT_NEAR(fx / 4000.0, 0.5, 0.04);
  EXPECT_NEAR(fy / 4000.0, 0.5, 0.04);
  EXPECT_NEAR(both / 4000.0, 0.25, 0.03);
  EXPECT_EQ(x_max, 6);
  EXPECT_EQ(y_max, 4);
  const PairAugmentation none = sample_pair_augmentation(10, 8, 4, false, rng);
  EXPECT_FALSE(none.flip_x || none.flip_y);
}

namespace {
// A tiny pretraining setup: two hand-written 48x40 sequences with many events, a small simulated
// TUM-VIE task list for validation, a random teacher.
struct TinyCorpus {
  std::string root, tasks;
  TinyCorpus() {
    root = tmpdir("stage");
    fs::create_directories(root + "/train");
    write_pairs_sequence(root + "/train/s0", 48, 40, {false, false, false, false, false, false}, 400);
    write_pairs_sequence(root + "/train/s1", 48, 40, {false, false, false, false, false, false}, 400);
    SimulateOptions o;
    o.rig = RigKind::kTumVie;
    o.seconds = 0.12;
    o.textures = {"baboon.jpg", "fruits.jpg", "board.jpg"};
    o.frame_scale = o.event_scale = 0.25;
    o.event_window_us = 30'000;
    o.tasks_per_group = 2;
    o.task_offset_frames = 1;
    o.progress = false;
    o.seed = 4;
    simulate_dataset(o, root + "/val");
    tasks = root + "/val/tasks.json";
  }
  ~TinyCorpus() { fs::remove_all(root); }
  nlohmann::ordered_json config() const {
    nlohmann::ordered_json c = pretrain_config_defaults();
    c["batch"] = 2;
    c["data"]["roots"] = {root + "/train"};
    c["data"]["crop"] = 32;
    c["data"]["window_us"] = 60'000;
    c["validation"]["tasks"] = tasks;
    c["validation"]["limit"] = 2;
    c["precision"] = "fp32";
    return c;
  }
};
std::unique_ptr<nn::SuperPoint> random_teacher() {
  Rng rng(11);
  auto t = std::make_unique<nn::SuperPoint>(rng);
  nn::he_init(*t, rng);
  return t;
}
}  // namespace

TEST(PretrainStage, DeterministicBatchesLearningAndValidation) {
  if (!fs::is_directory(photo_directory())) GTEST_SKIP() << "photo directory " << photo_directory() << " missing";
  const TinyCorpus corpus;
  PretrainStage stage(corpus.config(), random_teacher(), {{"file", "random"}});
  EXPECT_EQ(stage.pairs().size(), 10u);  // 6 frames each, the first lacks 60 ms of history
  EXPECT_EQ(stage.steps_per_epoch(), 5);
  // make_batch depends on the step alone: two calls give the same losses on a fresh network.
  PretrainStage twin(corpus.config(), random_teacher(), {{"file", "random"}});
  const auto b1 = stage.make_batch(3), b2 = twin.make_batch(3);
  stage.model().train();
  twin.model().train();
  const std::vector<double> l1 = stage.train_step(*b1), l2 = twin.train_step(*b2);
  ASSERT_EQ(l1.size(), 5u);
  for (size_t i = 0; i < l1.size(); ++i) EXPECT_EQ(l1[i], l2[i]) << stage.loss_names()[i];
  for (double v : l1) EXPECT_TRUE(std::isfinite(v));
  EXPECT_GT(l1[1], 0);  // latent
  EXPECT_GT(l1[2], 0);  // KL
  EXPECT_GT(l1[3], 0);  // hinge
  EXPECT_GT(l1[4], 0);  // some cells hold events
  EXPECT_LE(l1[4], 1);
  EXPECT_NEAR(l1[0], l1[1] + l1[2] + l1[3], 1e-5 * std::abs(l1[0]));
  // Adam on one fixed batch: the distillation loss must fall well below its start.
  Rng rng(0);
  AdamOptions ao;
  ao.lr = 1e-3;
  Adam opt(stage.model().trainable_parameters(), ao, true);
  const auto fixed = stage.make_batch(0);
  double first = 0, last = 0;
  for (int it = 0; it < 30; ++it) {
    opt.zero_grad();
    const double l = stage.train_step(*fixed)[0];
    if (it == 0) first = l;
    last = l;
    opt.step();
  }
  EXPECT_LT(last, 0.6 * first);
  // Validation runs the whole pose pipeline on the task list: AUCs are in [0, 1], ordered.
  const std::vector<double> v = stage.validate();
  ASSERT_EQ(v.size(), stage.validation_names().size());
  for (size_t i = 0; i < 6; ++i) EXPECT_TRUE(v[i] >= 0 && v[i] <= 1) << stage.validation_names()[i] << " " << v[i];
  EXPECT_LE(v[1], v[2]);  // AUC@5 <= AUC@10 <= AUC@20
  EXPECT_LE(v[2], v[0]);
}

TEST(PretrainStage, ConfigErrorsNameTheKey) {
  if (!fs::is_directory(photo_directory())) GTEST_SKIP() << "photo directory " << photo_directory() << " missing";
  const TinyCorpus corpus;
  auto expect_error = [&](nlohmann::ordered_json c, const std::string& needle) {
    try {
      PretrainStage s(c, random_teacher(), {});
      ADD_FAILURE() << "no error for " << needle;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  auto c = corpus.config();
  c["data"]["crop"] = 64;  // the sequences are 48x40
  expect_error(c, "data.crop");
  c = corpus.config();
  c["data"]["roots"] = nlohmann::ordered_json::array();
  expect_error(c, "data.roots");
  c = corpus.config();
  c["validation"]["tasks"] = "";
  expect_error(c, "validation.tasks");
  c = corpus.config();
  c["loss"]["tau"] = 0.0;
  expect_error(c, "loss.tau");
  c = corpus.config();
  c["loss"]["objective"] = "mse";
  expect_error(c, "loss.objective");
}

// The ablation objective (EI-Nexus' regression losses, B 3.1) runs through the same stage: its own
// log columns, a total that adds up, a fixed batch it learns.
TEST(PretrainStage, EiNexusRegressionAblationLearns) {
  if (!fs::is_directory(photo_directory())) GTEST_SKIP() << "photo directory " << photo_directory() << " missing";
  const TinyCorpus corpus;
  auto c = corpus.config();
  c["loss"]["objective"] = "einexus-regression";
  c["loss"]["latent"] = false;
  PretrainStage stage(c, random_teacher(), {});
  EXPECT_EQ(stage.loss_names(), (std::vector<std::string>{"loss", "latent", "score_mse", "desc_mae", "event_cells"}));
  stage.model().train();
  AdamOptions ao;
  ao.lr = 1e-3;
  Adam opt(stage.model().trainable_parameters(), ao, true);
  const auto fixed = stage.make_batch(1);
  double first = 0, last = 0;
  for (int it = 0; it < 30; ++it) {
    opt.zero_grad();
    const std::vector<double> l = stage.train_step(*fixed);
    if (it == 0) {
      first = l[0];
      EXPECT_EQ(l[1], 0.0);  // latent off
      EXPECT_GT(l[2], 0.0);
      EXPECT_GT(l[3], 0.0);
      EXPECT_NEAR(l[0], l[2] + l[3], 1e-6 * l[0]);
    }
    last = l[0];
    opt.step();
  }
  EXPECT_LT(last, 0.7 * first);
}

// The paper's ablation row 1 (KL score term, B 3.1's descriptor MAE) is the two objectives' terms
// put together: on the same network and batch its score term is kl-hinge's KL and its descriptor
// term is einexus-regression's MAE, bit for bit, and the total adds them to the latent term.
TEST(PretrainStage, KlRegressionTakesEachTermFromItsObjective) {
  if (!fs::is_directory(photo_directory())) GTEST_SKIP() << "photo directory " << photo_directory() << " missing";
  const TinyCorpus corpus;
  auto losses = [&](const std::string& objective, std::vector<std::string>* names) {
    auto c = corpus.config();
    c["loss"]["objective"] = objective;
    PretrainStage stage(c, random_teacher(), {});
    if (names) *names = stage.loss_names();
    stage.model().train();
    return stage.train_step(*stage.make_batch(2));
  };
  std::vector<std::string> names;
  const std::vector<double> mixed = losses("kl-regression", &names);
  EXPECT_EQ(names, (std::vector<std::string>{"loss", "latent", "kl", "desc_mae", "event_cells"}));
  const std::vector<double> klh = losses("kl-hinge", nullptr), reg = losses("einexus-regression", nullptr);
  EXPECT_EQ(mixed[1], klh[1]);  // the latent term
  EXPECT_EQ(mixed[2], klh[2]);  // KL
  EXPECT_EQ(mixed[3], reg[3]);  // MAE
  EXPECT_NE(klh[3], reg[3]);    // the hinge and the MAE differ, so the check above picks one
  EXPECT_NE(klh[2], reg[2]);
  EXPECT_GT(mixed[1], 0.0);
  EXPECT_NEAR(mixed[0], mixed[1] + mixed[2] + mixed[3], 1e-6 * mixed[0]);
}
