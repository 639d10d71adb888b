#include "train/trainer.h"

#include <csignal>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <future>
#include <limits>
#include <optional>
#include <sstream>

#include "core/dist.h"
#include "core/error.h"
#include "core/file_io.h"
#include "autograd/ops.h"
#include "core/precision.h"
#include "core/progress.h"
#include "train/checkpoint.h"
#include "train/config.h"
#include "train/schedule.h"

namespace evn::train {

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;

json common_config_defaults(const std::string& stage) {
  json j;
  j["stage"] = stage;
  j["seed"] = 0;
  j["steps"] = 1000;
  j["batch"] = 16;
  j["precision"] = "bf16";  // the convergence evidence allows it (README "Precision")
  j["memory"] = "fast";     // activation memory (autograd/ops.h): fast, or lean (each activation once, slower)
  j["optimizer"] = {{"lr", 1e-3}, {"beta1", 0.9}, {"beta2", 0.999}, {"eps", 1e-8}, {"weight_decay", 0.0},
                    {"schedule", "cosine"}, {"warmup_steps", 0}, {"min_lr", 1e-5}};
  j["clip_grad_norm"] = 0.0;  // 0: off
  j["checkpoint_every"] = 100;
  j["validate_every"] = 500;
  // Also validate the initial weights before step 1, so best.safetensors is the initial model where
  // no trained step beats it (fine-tuning stages: an adaptation must earn its place).
  j["validate_initial"] = false;
  j["log_every"] = 10;
  return j;
}

std::atomic<int>& stop_signal() {
  static std::atomic<int> s{0};
  return s;
}

void TrainerOptions::check() const {
  if (run_dir.empty()) fail("train", "a run directory is required (--run DIR)");
}

namespace {

// Keys added after runs were made, with the value those runs computed with: a saved config that
// lacks one resumes as if it held that value.
const std::vector<std::pair<const char*, json>> kAddedKeys = {{"memory", "fast"}, {"validate_initial", false}};

// Sets the process's activation memory for a scope (a run), then restores the previous one.
struct ActivationMemoryScope {
  explicit ActivationMemoryScope(ag::ActivationMemory m) : prev(ag::activation_memory()) { ag::set_activation_memory(m); }
  ~ActivationMemoryScope() { ag::set_activation_memory(prev); }
  ag::ActivationMemory prev;
};

// Keys that may change between sessions of one run: they do not change what is computed.
bool resumable_change(const std::string& key) {
  return key == "checkpoint_every" || key == "log_every";
}

extern "C" void on_stop_signal(int sig) { stop_signal().store(sig); }

struct SignalScope {  // SIGINT / SIGTERM -> stop_signal() for the loop's lifetime
  struct sigaction old_int {}, old_term {};
  SignalScope() {
    stop_signal().store(0);
    struct sigaction sa {};
    sa.sa_handler = on_stop_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, &old_int);
    sigaction(SIGTERM, &sa, &old_term);
  }
  ~SignalScope() {
    sigaction(SIGINT, &old_int, nullptr);
    sigaction(SIGTERM, &old_term, nullptr);
  }
};

int64_t get_int(const json& c, const char* key, int64_t lo) {
  const int64_t v = c.at(key).get<int64_t>();
  if (v < lo) fail("config", "'", key, "' = ", v, " must be >= ", lo);
  return v;
}

std::string csv_header(const Stage& s) {
  std::string h = "step";
  for (const auto& n : s.loss_names()) h += "," + n;
  h += ",lr,samples_per_s";
  for (const auto& n : s.validation_names()) h += ",val_" + n;
  return h + ",wall_s\n";
}

// The log's rows up to `step` (a row past the checkpoint, or a torn last line, is dropped).
std::string log_upto(const std::string& path, int64_t step, const std::string& header) {
  std::ifstream f(path);
  std::string line, out = header;
  if (!f) return out;
  std::getline(f, line);  // header
  while (std::getline(f, line)) {
    if (f.eof() && !line.empty()) break;  // no newline: torn by a kill
    char* end = nullptr;
    const long long s = std::strtoll(line.c_str(), &end, 10);
    if (end == line.c_str() || *end != ',' || s > step) break;
    out += line + "\n";
  }
  return out;
}

std::string fmt(double v) {
  if (std::isnan(v)) return "";
  char b[32];
  std::snprintf(b, sizeof b, "%.6g", v);
  return b;
}

}  // namespace

TrainResult run_training(Stage& stage, const json& config, const TrainerOptions& o) {
  o.check();
  const std::string dir = o.run_dir;
  const Shard shard = world_shard();
  const bool root = shard.rank == 0, multi = shard.ranks > 1;
  if (multi) {
    if (!stage.data_parallel())
      fail("train", "stage '", config.at("stage").get<std::string>(), "' does not train over MPI ranks (", dist::describe(),
           "); run it as one process");
    if (stage.samples_per_step() < shard.ranks)
      fail("train", "a global batch of ", stage.samples_per_step(), " cannot be shared by ", shard.ranks,
           " ranks: use at most ", stage.samples_per_step(), " ranks or a larger 'batch'");
    stage.set_shard(shard);
  }
  fs::create_directories(dir);
  std::optional<DirLock> lock;  // rank 0 owns the run directory
  if (root) lock.emplace(dir);
  const std::string cfg_path = dir + "/config.json", ckpt = dir + "/checkpoint.safetensors", log_path = dir + "/log.csv",
                    best_path = dir + "/best.safetensors", final_path = dir + "/final.safetensors";
  if (root) {
    for (const auto& e : fs::directory_iterator(dir)) {  // a kill mid-write leaves a temp file behind
      const std::string n = e.path().filename().string();
      if (n.size() > 1 && n[0] == '.' && n.find(".tmp.") != std::string::npos) fs::remove(e.path());
    }
    if (o.force_new)
      for (const std::string& p : {ckpt, best_path, final_path, log_path, cfg_path}) fs::remove(p);
  }
  dist::barrier();
  const int64_t steps = get_int(config, "steps", 1), log_every = get_int(config, "log_every", 1),
                val_every = get_int(config, "validate_every", 1), ckpt_every = get_int(config, "checkpoint_every", 1);
  const json& oc = config.at("optimizer");
  AdamOptions ao;
  ao.lr = oc.at("lr").get<double>();
  ao.beta1 = oc.at("beta1").get<double>();
  ao.beta2 = oc.at("beta2").get<double>();
  ao.eps = oc.at("eps").get<double>();
  ao.weight_decay = oc.at("weight_decay").get<double>();
  ao.check();
  const std::string sched_name = oc.at("schedule").get<std::string>();
  if (sched_name != "cosine" && sched_name != "constant")
    fail("config", "'optimizer.schedule' = '", sched_name, "' (expected cosine or constant)");
  CosineSchedule sched;
  sched.base_lr = ao.lr;
  sched.min_lr = sched_name == "constant" ? ao.lr : oc.at("min_lr").get<double>();
  sched.total_steps = steps;
  sched.warmup_steps = oc.at("warmup_steps").get<int64_t>();
  if (sched.warmup_steps < 0 || sched.warmup_steps >= steps)
    fail("config", "'optimizer.warmup_steps' = ", sched.warmup_steps, " must be in [0, steps = ", steps, ")");
  if (sched.min_lr < 0 || sched.min_lr > ao.lr)
    fail("config", "'optimizer.min_lr' = ", sched.min_lr, " must be in [0, optimizer.lr = ", ao.lr, "]");
  sched.check();
  const double clip = config.at("clip_grad_norm").get<double>();
  stage.model().set_precision(effective_precision(parse_precision(config.at("precision").get<std::string>(), "precision")));
  const ActivationMemoryScope memory_scope(
      ag::parse_activation_memory(config.at("memory").get<std::string>(), "config key 'memory' ="));
  stage.model().train();

  if (fs::exists(ckpt) && fs::exists(cfg_path)) {  // a config without a checkpoint is no run yet
    json saved = read_json_file(cfg_path);
    for (const auto& [key, value] : kAddedKeys)
      if (!saved.contains(key)) saved[key] = value;
    std::string keys;
    for (const std::string& k : config_differences(saved, config))
      if (!resumable_change(k)) keys += (keys.empty() ? "" : ", ") + k;
    if (!keys.empty())
      fail("train", dir, " holds a run with another config (differs in: ", keys,
           "); pass --force-new to start over there, or choose another --run");
  }
  const std::string cfg_text = config.dump(2) + "\n";
  if (root) write_file_atomic(cfg_path, cfg_text.data(), cfg_text.size());

  // AdamW (decoupled decay) where the stage's config asks for it; the teacher's stages train without decay.
  const bool decoupled = oc.contains("decoupled_weight_decay") && oc.at("decoupled_weight_decay").get<bool>();
  Adam opt(stage.model().trainable_parameters(), ao, decoupled);
  Rng rng(config.at("seed").get<uint64_t>());
  TrainResult r;
  double wall0 = 0, best = -std::numeric_limits<double>::infinity();
  if (fs::exists(ckpt)) {
    TrainState ts{&stage.model(), &opt, stage.ema_model(), &rng, 0};
    std::map<std::string, std::string> md;
    r.start_step = load_checkpoint(ckpt, ts, &md);
    if (auto it = md.find("wall_seconds"); it != md.end()) wall0 = std::stod(it->second);
    if (auto it = md.find("best"); it != md.end()) best = std::stod(it->second);
    if (root)
      std::fprintf(stderr, "[train] resuming %s at step %lld of %lld\n", dir.c_str(), static_cast<long long>(r.start_step),
                   static_cast<long long>(steps));
  }
  const std::string header = csv_header(stage);
  std::ofstream log;
  if (root) {
    const std::string kept = log_upto(log_path, r.start_step == 0 ? -1 : r.start_step, header);  // fresh: all stale
    write_file_atomic(log_path, kept.data(), kept.size());
    log.open(log_path, std::ios::app);
  }
  if (multi && root)
    std::fprintf(stderr, "[train] data parallel over %d ranks: %lld samples per rank of a global batch of %lld\n",
                 shard.ranks, static_cast<long long>(shard.size(stage.samples_per_step())),
                 static_cast<long long>(stage.samples_per_step()));
  dist::reset_comm_stats();
  int64_t comm_steps = 0;
  const size_t nl = stage.loss_names().size(), nv = stage.validation_names().size();

  SignalScope signals;
  using clock = std::chrono::steady_clock;
  const auto t_start = clock::now();
  auto wall = [&] { return wall0 + std::chrono::duration<double>(clock::now() - t_start).count(); };
  auto save_ckpt = [&](int64_t step) {
    TrainState ts{&stage.model(), &opt, stage.ema_model(), &rng, static_cast<long>(step)};
    char b[64], c[64];
    std::snprintf(b, sizeof b, "%.17g", wall());
    std::snprintf(c, sizeof c, "%.17g", best);
    save_checkpoint(ckpt, ts, {{"recipe", config.dump()}, {"wall_seconds", b}, {"best", c}, {"stage", config.at("stage").get<std::string>()}});
  };

  int64_t step = r.start_step;
  std::future<std::unique_ptr<Stage::Batch>> next;
  if (step < steps) next = std::async(std::launch::async, [&stage, step] { return stage.make_batch(step); });
  Progress bar("train " + config.at("stage").get<std::string>(), steps, "steps");
  bar.resume_from(step);
  std::vector<double> acc(nl, 0.0);
  int64_t acc_n = 0;
  auto t_window = clock::now();
  int64_t window_steps = 0;
  std::string note;
  auto validate = [&] {  // on every rank: a stage may deal its validation round them (PoseValidator)
    std::vector<double> val = stage.validate();
    if (val.size() != nv) fail("train", "stage returned ", val.size(), " validation figures, expected ", nv);
    if (multi) dist::broadcast(val.data(), val.size() * sizeof(double));  // rank 0's figures rule
    stage.model().train();
    r.last_validation = val;
    return val;
  };
  auto save_best = [&](int64_t at, const std::vector<double>& val) {  // best.safetensors, its recipe and figures
    best = val[0];
    json recipe = config;
    recipe["step"] = at;
    recipe["provenance"] = stage.provenance();
    for (size_t i = 0; i < nv; ++i) recipe["figures"][stage.validation_names()[i]] = val[i];
    if (root) stage.model().save(best_path, nn::weights_metadata(stage.architecture(), recipe));
  };
  if (step == 0 && stage.validates() && config.at("validate_initial").get<bool>()) {
    const std::vector<double> val = validate();
    save_best(0, val);
    if (root) {
      std::string row = "0";  // no losses yet: empty cells, as the validation cells of other rows
      for (size_t i = 0; i < nl + 2; ++i) row += ",";
      for (double v : val) row += "," + fmt(v);
      row += "," + fmt(wall()) + "\n";
      log << row << std::flush;
      note = "val " + stage.validation_names()[0] + " " + fmt(val[0]) + " (initial weights)";
      if (o.on_log) o.on_log(dir);
    }
  }
  while (step < steps) {
    std::unique_ptr<Stage::Batch> batch = next.get();
    if (step + 1 < steps) next = std::async(std::launch::async, [&stage, s = step + 1] { return stage.make_batch(s); });
    const double lr = sched.lr(step);
    opt.set_lr(lr);
    opt.zero_grad();
    std::vector<double> losses;
    {
      const SyncBatchNormScope sync;  // BatchNorm over the global batch (no-op on one rank)
      losses = stage.train_step(*batch);
    }
    if (multi) {
      allreduce_gradients(opt.params());
      ++comm_steps;
    }
    if (losses.size() != nl) fail("train", "stage returned ", losses.size(), " losses, expected ", nl);
    if (!std::isfinite(losses[0]))
      fail("train", "loss is ", losses[0], " at step ", step, ": diverged (lower optimizer.lr or set clip_grad_norm); the "
           "last checkpoint is kept");
    if (clip > 0) clip_grad_norm(opt.params(), clip);
    opt.step();
    ++step;
    stage.after_step(step);
    ++window_steps;
    for (size_t i = 0; i < nl; ++i) acc[i] += losses[i];
    ++acc_n;
    const bool do_val = stage.validates() && (step % val_every == 0 || step == steps);
    bool stop = stop_signal().load() != 0;
    std::vector<double> val(nv, std::numeric_limits<double>::quiet_NaN());
    if (do_val) {
      val = validate();
      if (val[0] > best) save_best(step, val);
    }
    if (root && (step % log_every == 0 || step == steps || do_val || stop)) {
      const double sec = std::chrono::duration<double>(clock::now() - t_window).count();
      std::string row = std::to_string(step);
      for (size_t i = 0; i < nl; ++i) row += "," + fmt(acc[i] / static_cast<double>(acc_n));
      row += "," + fmt(lr) + "," + fmt(sec > 0 ? window_steps * stage.samples_per_step() / sec : 0);
      for (double v : val) row += "," + fmt(v);
      row += "," + fmt(wall()) + "\n";
      log << row << std::flush;
      note = "loss " + fmt(acc[0] / static_cast<double>(acc_n));
      if (do_val) note += " | val " + stage.validation_names()[0] + " " + fmt(val[0]);
      std::fill(acc.begin(), acc.end(), 0.0);
      acc_n = 0;
      t_window = clock::now();
      window_steps = 0;
      if (o.on_log) o.on_log(dir);
    }
    stop = stop || stop_signal().load() != 0;  // a signal during validation or logging counts now
    if (multi) {  // a signal on any rank stops every rank after this step
      std::vector<double> flag{stop ? 1.0 : 0.0};
      sum_over_ranks(flag);
      stop = flag[0] > 0;
    }
    if (root && (step % ckpt_every == 0 || step == steps || stop)) save_ckpt(step);
    if (o.progress && root) bar.update(step, note);
    if (stop) {
      r.interrupted = true;
      if (root) std::fprintf(stderr, "\n[train] signal %d: checkpoint written at step %lld; run the same command to resume\n",
                   stop_signal().load(), static_cast<long long>(step));
      break;
    }
  }
  if (next.valid()) next.wait();
  if (root && multi && comm_steps > 0) {
    const dist::CommStats cs = dist::comm_stats();
    std::fprintf(stderr, "[train] communication per step and rank: %.3f MB in %.0f messages, %.0f reductions "
                 "(gradients, BatchNorm statistics, loss counts and figures)\n",
                 static_cast<double>(cs.bytes_sent) / 1e6 / static_cast<double>(comm_steps),
                 static_cast<double>(cs.messages) / static_cast<double>(comm_steps),
                 static_cast<double>(cs.reductions) / static_cast<double>(comm_steps));
  }
  if (root && !r.interrupted && step == steps && !fs::exists(final_path)) {  // the weights the run ends with
    json recipe = config;
    recipe["step"] = step;
    recipe["provenance"] = stage.provenance();
    stage.model().save(final_path, nn::weights_metadata(stage.architecture(), recipe));
  }
  if (o.progress && root && !r.interrupted) bar.finish(note);
  r.end_step = step;
  r.best = best;
  r.wall_seconds = wall();
  return r;
}

}  // namespace evn::train
