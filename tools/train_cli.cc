#include "tools/train_cli.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <opencv2/core.hpp>
#include <sstream>

#include "core/dist.h"
#include "core/error.h"
#include "core/file_io.h"
#include "core/parallel.h"
#include "core/precision.h"
#include "geometry/image_mat.h"
#include "tools/plot.h"
#include "tools/model_cli.h"
#include "train/config.h"
#include "train/distill.h"
#include "train/homographic_adaptation.h"
#include "train/magicpoint.h"
#include "train/pretrain_stage.h"
#include "train/superpoint_stage.h"
#include "train/trainer.h"

namespace evn::tools {

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;

namespace {

struct TrainArgs {
  std::string stage, config, run, preview;
  std::vector<std::string> set, data;
  bool force_new = false, quiet = false, print_config = false, curves = false;
  int threads = 0;
};

json stage_defaults(const std::string& stage) {
  if (stage == "magicpoint") return train::magicpoint_config_defaults();
  if (stage == "superpoint") return train::superpoint_config_defaults();
  if (stage == "pretrain") return train::pretrain_config_defaults();
  if (stage == "distill") return train::distill_config_defaults();
  fail("train", "unknown stage '", stage, "' (expected magicpoint, superpoint, pretrain or distill)");
}

// log.csv -> loss.png (losses against step) and validation.png (figures against training hours).
void redraw_curves(const std::string& dir) {
  std::ifstream f(dir + "/log.csv");
  std::string line;
  if (!std::getline(f, line)) return;
  std::vector<std::string> cols;
  {
    std::stringstream ss(line);
    std::string c;
    while (std::getline(ss, c, ',')) cols.push_back(c);
  }
  LinePlot loss{"training loss", "step", "loss", {}, 5}, val{"validation", "training wall time (h)", "figure", {}, 1};
  while (std::getline(f, line)) {
    std::vector<std::string> v;
    std::stringstream ss(line);
    std::string c;
    while (std::getline(ss, c, ',')) v.push_back(c);
    if (v.size() < cols.size()) v.resize(cols.size());
    const double step = std::atof(v[0].c_str()), hours = std::atof(v.back().c_str()) / 3600;
    for (size_t i = 1; i + 1 < cols.size(); ++i) {
      if (v[i].empty()) continue;
      const double y = std::atof(v[i].c_str());
      // Matches per task are a count, not a fraction: they would flatten the AUC curves.
      if (cols[i] == "val_matches") continue;
      if (cols[i].rfind("val_", 0) == 0) val.series[cols[i].substr(4)].push_back({hours, y});
      else if (cols[i] != "lr" && cols[i] != "samples_per_s") loss.series[cols[i]].push_back({step, y});
    }
  }
  if (!loss.series.empty()) write_line_plot(dir + "/loss.png", loss);
  if (!val.series.empty()) write_line_plot(dir + "/validation.png", val);
}

int run(const TrainArgs& a) {
  set_num_threads(a.threads);
  cv::setNumThreads(1);  // the loader thread's OpenCV calls stay on it: no second pool fighting the trainer
  const json defaults = stage_defaults(a.stage);
  json user = json::object();
  if (!a.config.empty()) user = train::read_json_file(a.config);
  for (const std::string& kv : a.set) {  // --set a.b=value: JSON when it parses, else a string
    const size_t eq = kv.find('=');
    if (eq == std::string::npos || eq == 0) fail("train", "--set ", kv, ": expected KEY=VALUE (KEY dotted, e.g. data.labels)");
    json v;
    try {
      v = json::parse(kv.substr(eq + 1));
    } catch (const std::exception&) {
      v = kv.substr(eq + 1);
    }
    json* at = &user;
    std::stringstream ks(kv.substr(0, eq));
    std::string part, last;
    std::vector<std::string> parts;
    while (std::getline(ks, part, '.')) parts.push_back(part);
    for (size_t i = 0; i + 1 < parts.size(); ++i) {
      if (!at->contains(parts[i]) || !(*at)[parts[i]].is_object()) (*at)[parts[i]] = json::object();
      at = &(*at)[parts[i]];
    }
    (*at)[parts.back()] = v;
  }
  if (!a.data.empty()) {  // --data DIR: the target recordings (distill), as data.roots
    if (a.stage != "distill") fail("train", "--data is for distill's target recordings; ", a.stage, " reads data.roots");
    user["data"]["roots"] = a.data;
  }
  if (user.contains("stage") && user["stage"] != a.stage)
    fail("train", a.config, ": 'stage' is ", user["stage"].dump(), " but the command trains ", a.stage);
  const json cfg = train::merge_config(defaults, user, a.config.empty() ? "defaults" : a.config);
  if (a.print_config) {
    std::printf("%s\n", cfg.dump(2).c_str());
    return 0;
  }
  if (!a.preview.empty()) {
    if (a.stage != "magicpoint") fail("train", "--preview is for magicpoint's synthetic shapes");
    fs::create_directories(a.preview);
    train::ShapesOptions so;
    so.height = cfg["data"]["height"].get<int>();
    so.width = cfg["data"]["width"].get<int>();
    so.blur_sigma_max = cfg["data"]["blur_sigma_max"].get<double>();
    so.noise_sigma_max = cfg["data"]["noise_sigma_max"].get<double>();
    const cv::Mat sheet = train::shapes_preview(so, cfg["seed"].get<uint64_t>(), 6);
    geometry::write_png(a.preview + "/shapes.png", sheet);
    // The training view: augmented samples with the cell labels the loss sees.
    const cv::Mat aug = train::MagicPointStage(cfg).training_preview(24);
    geometry::write_png(a.preview + "/training.png", aug);
    std::printf("wrote %s/shapes.png (one row per kind, labels in red) and training.png (augmented, cell labels in "
                "red, cells outside the warp dimmed)\n", a.preview.c_str());
    return 0;
  }
  if (a.run.empty()) fail("train", "--run DIR is required");
  if (a.curves) {
    if (!fs::exists(a.run + "/log.csv")) fail("train", a.run, "/log.csv: no such file (--curves redraws a run's curves)");
    redraw_curves(a.run);
    std::printf("redrew %s/loss.png and %s/validation.png\n", a.run.c_str(), a.run.c_str());
    return 0;
  }
  std::unique_ptr<train::Stage> st;
  json run_cfg = cfg;
  if (a.stage == "magicpoint") {
    st = std::make_unique<train::MagicPointStage>(cfg);
  } else if (a.stage == "superpoint") {
    st = std::make_unique<train::SuperPointStage>(cfg);
  } else if (a.stage == "distill") {
    nlohmann::json tprov, iprov;
    auto teacher = load_superpoint_weights(cfg.at("teacher").get<std::string>(), &tprov);
    const std::string init_path = cfg.at("init").get<std::string>().empty() ? default_event_weights() : cfg.at("init").get<std::string>();
    auto init = load_event_branch_weights(init_path, &iprov);
    json prov;
    prov["teacher"] = json::parse(tprov.dump());
    prov["init"] = json::parse(iprov.dump());
    auto ds = std::make_unique<train::DistillStage>(cfg, std::move(init), std::move(teacher), prov);
    if (const double ep = cfg.at("epochs").get<double>(); ep > 0)
      run_cfg["steps"] = static_cast<int64_t>(std::ceil(ep * static_cast<double>(ds->steps_per_epoch())));
    st = std::move(ds);
  } else {
    nlohmann::json prov;
    auto teacher = load_superpoint_weights(cfg.at("teacher").get<std::string>(), &prov);
    auto ps = std::make_unique<train::PretrainStage>(cfg, std::move(teacher), json::parse(prov.dump()));
    // "epochs" > 0 sizes the run by the corpus: whole epochs, validation after each.
    if (const double ep = cfg.at("epochs").get<double>(); ep > 0) {
      run_cfg["steps"] = static_cast<int64_t>(std::ceil(ep * static_cast<double>(ps->steps_per_epoch())));
      run_cfg["validate_every"] = ps->steps_per_epoch();
    }
    st = std::move(ps);
  }
  train::Stage& stage = *st;
  train::TrainerOptions o;
  o.run_dir = a.run;
  o.force_new = a.force_new;
  o.progress = !a.quiet;
  o.on_log = [](const std::string& d) {
    try {
      redraw_curves(d);
    } catch (const std::exception& e) {  // a curve is a convenience: never stop training for it
      std::fprintf(stderr, "[train] curves not redrawn: %s\n", e.what());
    }
  };
  const train::TrainResult r = train::run_training(stage, run_cfg, o);
  const std::string best = std::isfinite(r.best) ? "best " + stage.validation_names()[0] + " " + std::to_string(r.best)
                                                  : std::string("no validation yet");
  if (dist::is_root())
    std::printf("%s %s: steps %lld -> %lld, %s, %.1f s of training in all\n", a.stage.c_str(),
              r.interrupted ? "interrupted" : "done", static_cast<long long>(r.start_step),
              static_cast<long long>(r.end_step), best.c_str(), r.wall_seconds);
  return r.interrupted ? 128 + train::stop_signal().load() : 0;
}

struct AdaptArgs {
  std::string weights, images = "training", out, precision = "bf16";
  int homographies = 100, height = 240, width = 320, crops = 4, threads = 0;
  std::vector<double> scales = {1.0, 0.75, 0.5};
  uint64_t seed = 0;
  bool quiet = false;
};

int run_adapt(const AdaptArgs& a) {
  set_num_threads(a.threads);
  cv::setNumThreads(1);
  nlohmann::json prov;
  auto net = load_superpoint_weights(a.weights, &prov);
  train::LabelSetOptions o;
  o.adaptation.homographies = a.homographies;
  o.crops.height = a.height;
  o.crops.width = a.width;
  o.crops.crops_per_scale = a.crops;
  o.crops.scales = a.scales;
  o.seed = a.seed;
  o.progress = !a.quiet;
  const auto photos = train::photographs_from(a.images, "--images");
  const auto t0 = std::chrono::steady_clock::now();
  const int64_t n = train::build_label_set(*net, effective_precision(parse_precision(a.precision, "--precision")), photos, o,
                                           a.out, prov.value("recipe_sha1", prov.value("git_blob_id", a.weights)));
  const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  int64_t kp = 0;
  for (const auto& e : train::read_label_set(a.out)) kp += static_cast<int64_t>(e.keypoints.size());
  std::printf("%lld crops of %zu photographs, %.1f keypoints per crop, in %s (%.1f s)\n", static_cast<long long>(n),
              photos.size(), n ? static_cast<double>(kp) / static_cast<double>(n) : 0.0, a.out.c_str(), sec);
  return 0;
}

}  // namespace

void add_adaptation_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<AdaptArgs>();
  auto* c = app.add_subcommand("homographic-adaptation",
                               "Pseudo ground-truth keypoints for SuperPoint training: the detector's heat map averaged "
                               "over random homographies of crops and rescales of photographs, then NMS; resumable");
  c->add_option("--weights", a->weights, "detector weights (MagicPoint / SuperPoint .safetensors, or superpoint_v1.pth)")->required();
  c->add_option("--images", a->images, "a folder of photographs, or the photo registry's 'training' / 'validation' photographs")
      ->capture_default_str();
  c->add_option("--out", a->out, "label set directory (index.json, NNNNN.png, NNNNN.kp.npy)")->required();
  c->add_option("--homographies", a->homographies, "homographies per crop (the identity included)")->capture_default_str();
  c->add_option("--height", a->height, "crop height")->capture_default_str();
  c->add_option("--width", a->width, "crop width")->capture_default_str();
  c->add_option("--scales", a->scales, "rescales of each photograph's working image")->capture_default_str();
  c->add_option("--crops-per-scale", a->crops, "random crops at each scale")->capture_default_str();
  c->add_option("--seed", a->seed, "seed of the crops and homographies")->capture_default_str();
  c->add_option("--precision", a->precision, "fp32 or bf16 network")->capture_default_str();
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_flag("--quiet", a->quiet, "no progress bar");
  c->callback([a, &rc] { rc = run_adapt(*a); });
}

void add_train_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<TrainArgs>();
  auto* c = app.add_subcommand("train", "Train a stage with the shared trainer: a run directory with config.json, log.csv, "
                                        "curves, checkpoint.safetensors (resumed exactly when present) and best.safetensors");
  c->add_option("stage", a->stage, "magicpoint, superpoint, pretrain or distill")->required();
  c->add_option("--config", a->config, "JSON config; keys it omits take the defaults (--print-config shows them)");
  c->add_option("--run", a->run, "run directory (resumed when it holds a checkpoint)");
  c->add_option("--data", a->data, "distill: target recordings (TUM-VIE or MVSEC layout; events and frames only), "
                 "the same as --set data.roots=[DIR]; repeatable");
  c->add_option("--set", a->set, "override one config key, KEY=VALUE with a dotted KEY (data.labels=DIR); repeatable");
  c->add_flag("--force-new", a->force_new, "start over on a run directory that holds another run");
  c->add_flag("--print-config", a->print_config, "print the resolved config and exit");
  c->add_flag("--curves", a->curves, "redraw the run's loss.png and validation.png from its log.csv and exit");
  c->add_option("--preview", a->preview, "magicpoint: write a sheet of synthetic shapes with their labels to DIR and exit");
  c->add_option("--threads", a->threads, "threads (default: all cores); a run repeats bit for bit at a fixed count");
  c->add_flag("--quiet", a->quiet, "no progress bar");
  c->callback([a, &rc] { rc = run(*a); });
}

}  // namespace evn::tools
