#include "tools/demo_cli.h"

#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "core/error.h"
#include "core/file_io.h"
#include "tools/eval_cli.h"
#include "tools/model_cli.h"

extern char** environ;

namespace evn::tools {

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;

namespace {

struct DemoArgs {
  std::string out = "build/demo", data, heldout;
  double minutes = 20;
  int threads = 0, steps = 0, tasks = 20;
  double train_seconds = 4, heldout_seconds = 2;
  uint64_t seed = 0;
};

// Wall times of the stages on this project's reference machine (2 cores), scaled by 2 / threads.
// They plan the run; before training, the demo rescales them by how long the stages so far really
// took (a busy or slower machine), and sizes the self-distillation to what is left.
struct Costs {  // measured 2026-12-17 at 1 thread beside another one-thread job, halved
  double sim_train = 15;     // simulate --rig tumvie, training photographs: s per simulated second and calibration
  double sim_heldout = 31;   // validation photographs (finer texture: about 6x the events)
  double eval_per_task = 0.5;
  double eval_start = 3;     // loading the networks, the first frames
  double step = 1.9;         // one distill step at batch 8, 264x352, bf16 (idle machine)
  double train_start = 30;   // indexing, the first batch, the image teacher's first frames, the final validation
};

using Clock = std::chrono::steady_clock;

std::string fmt_duration(double s) {
  char b[32];
  if (s < 60) {
    std::snprintf(b, sizeof b, "%.0f s", s);
  } else {
    std::snprintf(b, sizeof b, "%dm%02ds", static_cast<int>(s) / 60, static_cast<int>(s) % 60);
  }
  return b;
}

std::string fmt_number(double v) {  // 4 -> "4", 0.25 -> "0.25"
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

std::string self_exe() {
  std::error_code ec;
  const fs::path p = fs::read_symlink("/proc/self/exe", ec);
  if (ec) fail("demo", "/proc/self/exe: ", ec.message(), " (the demo runs its stages as evnexus child processes)");
  return p.string();
}

std::string quoted(const std::vector<std::string>& args) {
  std::string s = "evnexus";
  for (const std::string& a : args) {
    const bool plain = !a.empty() && a.find_first_of(" \t\"'$[]{}*?;&|<>()") == std::string::npos;
    s += " " + (plain ? a : "'" + a + "'");
  }
  return s;
}

// Runs `evnexus ARGS` (this binary) with the terminal inherited: its progress bars are the demo's.
void run_child(const std::string& what, const std::vector<std::string>& args) {
  std::printf("$ %s\n", quoted(args).c_str());
  std::fflush(stdout);
  const std::string exe = self_exe();
  std::vector<std::string> store = {exe};
  store.insert(store.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (std::string& s : store) argv.push_back(s.data());
  argv.push_back(nullptr);
  pid_t pid = 0;
  if (const int e = posix_spawn(&pid, exe.c_str(), nullptr, nullptr, argv.data(), environ); e != 0)
    fail("demo", what, ": could not start ", exe, ": ", std::strerror(e));
  int status = 0;
  while (waitpid(pid, &status, 0) < 0)
    if (errno != EINTR) fail("demo", what, ": waitpid: ", std::strerror(errno));
  if (WIFSIGNALED(status))
    fail("demo", what, " was stopped by signal ", WTERMSIG(status), "; rerun the same demo command to go on from here");
  if (WEXITSTATUS(status) != 0)
    fail("demo", what, " failed (exit status ", WEXITSTATUS(status), "): ", quoted(args),
         " -- its message is above; rerun the demo to go on from here");
}

json read_json(const std::string& path) {
  std::ifstream f(path);
  if (!f) fail("demo", path, ": cannot open");
  try {
    return json::parse(f);
  } catch (const std::exception& e) {
    fail("demo", path, ": not JSON: ", e.what());
  }
}

// The recordings' layout under root (three levels deep, as train distill searches): "tumvie"
// (<seq>-events_left.h5), "mvsec" (<seq>_data.hdf5), or "" when there are none. MVSEC sequence
// names go to `mvsec_sequences`.
std::string detect_layout(const std::string& root, std::vector<std::string>* mvsec_sequences) {
  bool tumvie = false;
  auto ends = [](const std::string& n, const std::string& s) {
    return n.size() > s.size() && n.compare(n.size() - s.size(), s.size(), s) == 0;
  };
  for (const std::string& f : find_files(root, 3, [&](const fs::path& p) {
         const std::string n = p.filename().string();
         return ends(n, "-events_left.h5") || ends(n, "_data.hdf5");
       })) {
    const std::string n = fs::path(f).filename().string();
    if (ends(n, "-events_left.h5")) tumvie = true;
    if (ends(n, "_data.hdf5")) mvsec_sequences->push_back(n.substr(0, n.size() - 10));
  }
  std::sort(mvsec_sequences->begin(), mvsec_sequences->end());
  if (tumvie) return "tumvie";
  return mvsec_sequences->empty() ? "" : "mvsec";
}

struct Row {
  std::string name, weights, dir;
  json pooled;  // the eval summary's pooled group
};

int run(const DemoArgs& a) {
  const auto t0 = Clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(Clock::now() - t0).count(); };
  const int threads = a.threads > 0 ? a.threads : std::max(1u, std::thread::hardware_concurrency());
  const double scale = 2.0 / threads;
  Costs c;
  const double budget = a.minutes * 60;
  const std::string out = a.out;
  fs::create_directories(out);
  const std::vector<std::string> thr = {"--threads", std::to_string(threads)};

  // Where the target data and the held-out benchmark come from.
  std::string target = out + "/target", bench_kind = "dir", bench_root = out + "/heldout", layout = "tumvie";
  std::vector<std::string> mvsec_seqs;
  const bool own = !a.data.empty();
  if (own) {
    if (!fs::is_directory(a.data)) fail("demo", "--data ", a.data, ": not a directory");
    target = a.data;
    layout = detect_layout(a.data, &mvsec_seqs);
    if (layout.empty())
      fail("demo", "--data ", a.data, ": no recordings found (expected TUM-VIE <seq>-events_left.h5 or MVSEC "
           "<seq>_data.hdf5 within three levels)");
    if (!a.heldout.empty()) {
      bench_root = a.heldout;
      if (!fs::exists(bench_root + "/tasks.json")) fail("demo", "--heldout ", bench_root, ": no tasks.json");
    } else if (fs::exists(a.data + "/tasks.json")) {
      bench_root = a.data;
    } else {
      bench_kind = layout == "tumvie" ? "tumvie" : "mvsec-rpe";
      bench_root = a.data;
    }
  } else if (!a.heldout.empty()) {
    fail("demo", "--heldout is for --data (the simulated domain brings its own held-out part)");
  }
  const int heldout_tasks = 2 * a.tasks;  // TUM-VIE-like: calibrations A and B
  const double est_tasks = own ? 100 : heldout_tasks;
  const double t_sim = own ? 0 : scale * 2 * (c.sim_train * a.train_seconds + c.sim_heldout * a.heldout_seconds);
  const double t_eval = (c.eval_start + c.eval_per_task * est_tasks) * scale;
  const std::string shipped = shipped_weights("event_adapted_tumvie_sim.safetensors");
  const bool have_shipped = !shipped.empty();
  const int evals = 3 + have_shipped;
  double step_s = c.step * scale;
  int steps = a.steps;
  if (steps == 0) {
    const double left = budget - t_sim - evals * t_eval - c.train_start * scale - 10;
    steps = std::max(10, static_cast<int>(left / step_s));
  }
  std::printf("[demo] %s; %d thread%s; budget %s (--minutes)\n",
              own ? ("your recordings in " + a.data + " (" + layout + " layout)").c_str()
                  : "a simulated TUM-VIE-like target domain (training and held-out parts)",
              threads, threads == 1 ? "" : "s", fmt_duration(budget).c_str());
  std::printf("[demo] plan: %s simulating, %d evaluations of ~%s, self-distillation ~%d steps (~%s): about %s in all\n",
              fmt_duration(t_sim).c_str(), evals, fmt_duration(t_eval).c_str(), steps,
              fmt_duration(steps * step_s + c.train_start * scale).c_str(),
              fmt_duration(t_sim + evals * t_eval + steps * step_s + c.train_start * scale).c_str());
  std::fflush(stdout);

  int stage = 0;
  bool kept_any = false;  // a stage from an earlier run: its time was not measured now
  const int stages = (own ? 0 : 2) + evals + 1;
  auto header = [&](const std::string& what) {
    std::printf("\n[demo %d/%d] %s  (%s elapsed of %s)\n", ++stage, stages, what.c_str(), fmt_duration(elapsed()).c_str(),
                fmt_duration(budget).c_str());
    std::fflush(stdout);
  };
  auto simulate = [&](const std::string& dir, double seconds, uint64_t seed, const char* textures, int tasks) {
    if (fs::exists(dir + "/dataset.json")) {
      kept_any = true;
      std::printf("[demo] %s exists: kept\n", dir.c_str());
      return;
    }
    fs::remove_all(dir);
    std::vector<std::string> args = {"simulate", "--rig", "tumvie", "--sequences", "1", "--seconds", fmt_number(seconds),
                                     "--seed", std::to_string(seed), "--textures", textures, "--tasks", std::to_string(tasks),
                                     "--out", dir};
    args.insert(args.end(), thr.begin(), thr.end());
    run_child("simulate " + dir, args);
  };
  if (!own) {
    header("simulate the target domain's training part (photographs of the training split; its poses are never read)");
    simulate(target, a.train_seconds, 7001 + a.seed * 2, "training", 1);
    header("simulate the held-out part (photographs of the validation split, unseen seed)");
    simulate(bench_root, a.heldout_seconds, 7002 + a.seed * 2, "validation", a.tasks);
  } else if (bench_root == a.data) {
    std::printf("[demo] note: the held-out benchmark is built from the same recordings; self-distillation reads only "
                "their events and frames (no poses), so this is the paper's transductive setting\n");
  }
  auto evaluate = [&](const std::string& name, const std::string& dir, const std::vector<std::string>& extra,
                      const std::string& weights) {
    header("evaluate: " + name);
    if (!fs::exists(dir + "/summary.json")) {
      std::vector<std::string> args = {"eval", "--benchmark", bench_kind == "dir" ? bench_root : bench_kind};
      if (bench_kind != "dir") args.insert(args.end(), {"--data", bench_root});
      if (bench_kind == "mvsec-rpe") {
        std::string seqs;
        for (const std::string& s : mvsec_seqs) seqs += (seqs.empty() ? "" : ",") + s;
        args.insert(args.end(), {"--sequences", seqs});
      }
      args.insert(args.end(), extra.begin(), extra.end());
      args.insert(args.end(), {"--out", dir});
      args.insert(args.end(), thr.begin(), thr.end());
      run_child("eval " + name, args);
    } else {
      kept_any = true;
      std::printf("[demo] %s/summary.json exists: kept\n", dir.c_str());
    }
    const json s = read_json(dir + "/summary.json");
    return Row{name, weights, dir, s.at("groups").at("pooled")};
  };
  std::vector<Row> rows;
  rows.push_back(evaluate("pseudo-image baseline", out + "/eval-pseudo-image", {"--baseline", "pseudo-image"},
                          "SuperPoint on the latest-polarity image"));
  const std::string pretrained = default_event_weights();
  rows.push_back(evaluate("pretrained branch", out + "/eval-pretrained", {"--event-weights", pretrained}, pretrained));
  if (have_shipped) {
    rows.push_back(evaluate("shipped adaptation", out + "/eval-shipped-adaptation", {"--event-weights", shipped}, shipped));
  }

  // Self-distillation, sized to what is left of the budget (a rerun keeps the run's own size).
  const std::string run_dir = out + "/distill";
  if (fs::exists(run_dir + "/config.json")) {
    steps = read_json(run_dir + "/config.json").at("steps").get<int>();
  } else if (a.steps == 0) {
    // This machine against the reference: the stages so far, measured over planned (1 when some
    // were kept from an earlier run).
    const double planned = t_sim + (evals - 1) * t_eval;
    const double pace = kept_any ? 1.0 : std::clamp(elapsed() / std::max(planned, 1.0), 0.5, 4.0);
    const double left = budget - elapsed() - pace * (t_eval + c.train_start * scale) - 10;
    const int fit = static_cast<int>(left / (pace * step_s));
    std::printf("[demo] the stages so far took %s against %s planned (pace %.2f): %s left for self-distillation\n",
                fmt_duration(elapsed()).c_str(), fmt_duration(planned).c_str(), pace, fmt_duration(std::max(0.0, left)).c_str());
    step_s *= pace;
    if (fit < 10)
      std::printf("[demo] the budget is spent (%s left): self-distilling the minimum of 10 steps anyway\n",
                  fmt_duration(std::max(0.0, left)).c_str());
    steps = std::max(10, fit);
  }
  header("self-distil the pretrained branch on the target's events and frames, " + std::to_string(steps) + " steps (~" +
         fmt_duration(steps * step_s + c.train_start * scale) + ")");
  // Validation on the held-out task list when there is one (the trainer reads plain task lists);
  // the benchmarks built from raw recordings are only evaluated, after training.
  const std::string val_tasks = bench_kind == "dir" ? bench_root + "/tasks.json" : "";
  std::vector<std::string> train = {"train", "distill", "--config", std::string(EVN_SOURCE_DIR) + "/configs/distill/tumvie_sim.json",
                                    "--run", run_dir, "--data", target,
                                    "--set", "steps=" + std::to_string(steps),
                                    "--set", "validate_every=" + std::to_string(steps),
                                    "--set", "checkpoint_every=25",
                                    "--set", "validation.tasks=" + val_tasks,
                                    "--set", "validation.limit=0",
                                    "--set", "validate_initial=false",  // the pretrained row is evaluated anyway
                                    "--set", "seed=" + std::to_string(a.seed)};
  if (layout == "mvsec")  // METHOD A6's MVSEC-like recipe: 400 ms slices, EMA 0.999, crops within 346x260
    train.insert(train.end(), {"--set", "data.window_us=400000", "--set", "ema.momentum=0.999", "--set", "data.crop=[256,344]"});
  train.insert(train.end(), thr.begin(), thr.end());
  const double t_train0 = elapsed();
  const std::string adapted = run_dir + "/final.safetensors";  // written when the run completes
  if (!fs::exists(adapted)) run_child("train distill", train);
  const double t_train = elapsed() - t_train0;
  rows.push_back(evaluate("adapted now (" + std::to_string(steps) + " steps)", out + "/eval-adapted",
                          {"--event-weights", adapted}, adapted));
  if (!have_shipped)
    rows.push_back(Row{"shipped adaptation", "weights/event_adapted_tumvie_sim.safetensors: not shipped in this checkout", "", json()});

  // The table, in the order a reader compares: baseline, pretrained, adapted now, the long run.
  // Every evaluated row's pose-error curve goes on one picture in the same order, named by its prefix.
  std::vector<size_t> order;
  std::vector<std::pair<std::string, std::string>> curves;  // legend, results.csv
  for (const char* n : {"pseudo-image", "pretrained", "adapted now", "shipped"})
    for (size_t i = 0; i < rows.size(); ++i)
      if (rows[i].name.rfind(n, 0) == 0) {
        order.push_back(i);
        if (!rows[i].pooled.is_null()) curves.emplace_back(n, rows[i].dir + "/results.csv");
      }
  std::string md = "| method | AUC@5 | AUC@10 | AUC@20 | AUC@5 (SG) | AUC@10 (SG) | AUC@20 (SG) | matches | failures |\n"
                   "| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
  std::printf("\n[demo] done in %s (self-distillation %s). Relative pose on the held-out part (%s), AUC in %%:\n\n",
              fmt_duration(elapsed()).c_str(), fmt_duration(t_train).c_str(),
              bench_kind == "dir" ? bench_root.c_str() : (bench_kind + " " + bench_root).c_str());
  std::printf("%-30s | %6s %6s %6s | %6s %6s %6s | %7s %5s\n", "method", "AUC5", "AUC10", "AUC20", "sg@5", "sg@10", "sg@20",
              "matches", "fail");
  json results;
  results["budget_seconds"] = budget;
  results["wall_seconds"] = elapsed();
  results["distill_seconds"] = t_train;
  results["distill_steps"] = steps;
  results["threads"] = threads;
  results["benchmark"] = bench_kind == "dir" ? bench_root : bench_kind + ":" + bench_root;
  char line[512];
  for (size_t i : order) {
    const Row& r = rows[i];
    json jr = {{"method", r.name}, {"weights", r.weights}};
    if (r.pooled.is_null()) {
      std::printf("%-30s | %s\n", r.name.c_str(), r.weights.c_str());
      md += "| " + r.name + " | " + r.weights + " | | | | | | | |\n";
    } else {
      const auto ei = r.pooled.at("auc_einexus").get<std::vector<double>>();
      const auto sg = r.pooled.at("auc_superglue").get<std::vector<double>>();
      const double m = r.pooled.at("mean_matches").get<double>();
      const long long f = r.pooled.at("failures").get<long long>();
      std::printf("%-30s | %6.2f %6.2f %6.2f | %6.2f %6.2f %6.2f | %7.1f %5lld\n", r.name.c_str(), 100 * ei[0], 100 * ei[1],
                  100 * ei[2], 100 * sg[0], 100 * sg[1], 100 * sg[2], m, f);
      std::snprintf(line, sizeof line, "| %s | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.1f | %lld |\n", r.name.c_str(),
                    100 * ei[0], 100 * ei[1], 100 * ei[2], 100 * sg[0], 100 * sg[1], 100 * sg[2], m, f);
      md += line;
      jr["auc_einexus"] = ei;
      jr["auc_superglue"] = sg;
      jr["mean_matches"] = m;
      jr["failures"] = f;
      jr["eval"] = r.dir;
      jr["pose_error_curves"] = r.dir + "/pose_error_curves.png";
      jr["match_plots"] = r.dir + "/plots";
    }
    results["rows"].push_back(jr);
  }
  write_pose_error_curves(out + "/pose_error_curves.png", curves);
  results["pose_error_curves"] = out + "/pose_error_curves.png";
  std::printf("\n[demo] pictures: every method's pose-error curve in %s/pose_error_curves.png, match plots in "
              "%s/eval-*/plots/, each method's curves per sequence in %s/eval-*/pose_error_curves.png, the run's curves "
              "in %s/loss.png and validation.png\n", out.c_str(), out.c_str(), out.c_str(), run_dir.c_str());
  const std::string js = results.dump(2) + "\n";
  write_file_atomic(out + "/results.json", js.data(), js.size());
  write_file_atomic(out + "/results.md", md.data(), md.size());
  std::printf("[demo] wrote %s/results.md and results.json\n", out.c_str());
  return 0;
}

}  // namespace

void add_demo_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<DemoArgs>();
  auto* c = app.add_subcommand(
      "demo", "The main job end to end: simulate a small TUM-VIE-like target domain (or use --data), evaluate the "
              "pseudo-image baseline, the pretrained and the shipped adapted branch on its held-out part, self-distil "
              "within the time budget, evaluate again, print the table");
  c->add_option("--minutes", a->minutes, "time budget; the self-distillation gets what the other stages leave")
      ->check(CLI::Range(1.0, 10000.0))->capture_default_str();
  c->add_option("--out", a->out, "output directory (a rerun keeps the stages that finished)")->capture_default_str();
  c->add_option("--data", a->data, "your own target recordings (TUM-VIE or MVSEC layout) instead of the simulated domain");
  c->add_option("--heldout", a->heldout, "with --data: a benchmark directory with tasks.json (default: DATA/tasks.json, "
                                         "else the TUM-VIE / MVSEC-RPE tasks built from DATA)");
  c->add_option("--steps", a->steps, "self-distillation steps (default: as many as the budget allows)")->check(CLI::Range(1, 1000000));
  c->add_option("--train-seconds", a->train_seconds, "simulated target: seconds of the training part (each calibration)")
      ->check(CLI::Range(0.2, 600.0))->capture_default_str();
  c->add_option("--heldout-seconds", a->heldout_seconds, "simulated target: seconds of the held-out part")
      ->check(CLI::Range(0.2, 600.0))->capture_default_str();
  c->add_option("--tasks", a->tasks, "simulated target: held-out tasks per calibration")->check(CLI::Range(1, 10000))->capture_default_str();
  c->add_option("--seed", a->seed, "seed of the simulated domain and of the self-distillation")->capture_default_str();
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->callback([a, &rc] { rc = run(*a); });
}

}  // namespace evn::tools
