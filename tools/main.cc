// evnexus: the EvNexus command line. Subcommands:
//   selfcheck   the engine self-check (main job until the training pipeline lands)
//   bench step  the stable training-step benchmark (JSON keys are public interface)
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <sys/resource.h>

#include "core/cpu_peak.h"
#include "core/parallel.h"
#include "core/precision.h"
#include "core/progress.h"
#include "events/voxel_grid.h"
#include "tools/convergence_cli.h"
#include "tools/eval_cli.h"
#include "tools/events_cli.h"
#include "tools/model_cli.h"
#include "tools/simulate_cli.h"
#include "tools/train_cli.h"
#include "tools/homography_cli.h"
#include "train/synthetic_step.h"

namespace {

void apply_threads(int n) {
  evn::set_num_threads(n);
  cv::setNumThreads(evn::num_threads());
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n == 0 ? 0 : (n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]));
}

struct StepArgs {
  int64_t batch = 1, height = 256, width = 256;
  int steps = 5, threads = 0;
  uint64_t seed = 0;
  std::string precision = "fp32";
  bool json = false;
};

// Peak resident set of this process so far (Linux reports ru_maxrss in KiB).
long long max_rss_bytes() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<long long>(u.ru_maxrss) * 1024;
}

int run_step_bench(const StepArgs& a) {
  apply_threads(a.threads);
  evn::train::SyntheticStepOptions o;
  o.batch = a.batch;
  o.height = a.height;
  o.width = a.width;
  o.seed = a.seed;
  o.precision = evn::effective_precision(evn::parse_precision(a.precision, "--precision"));
  evn::train::SyntheticStep s(o);
  const evn::PeakResult peak = evn::measure_fma_peak(evn::num_threads(), 0.15, 3);
  s.step();  // warm-up: first-touch allocations and caches
  std::vector<double> secs;
  evn::Progress bar("bench step", a.steps, "steps");
  for (int i = 0; i < a.steps; ++i) {
    auto t0 = std::chrono::steady_clock::now();
    s.step();
    secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    bar.update(i + 1);
  }
  const double med = median(secs), gf = s.train_gflop();
  nlohmann::ordered_json j;
  j["benchmark"] = "train_step";
  j["model"] = "event_branch";
  j["batch"] = a.batch;
  j["height"] = a.height;
  j["width"] = a.width;
  j["steps"] = a.steps;
  j["threads"] = evn::num_threads();
  j["seconds_per_step"] = med;
  j["seconds_min"] = *std::min_element(secs.begin(), secs.end());
  j["seconds_all"] = secs;
  j["gflop_per_step"] = gf;
  j["gflops"] = gf / med;
  j["peak_gflops"] = peak.gflops;
  j["percent_of_peak"] = 100.0 * gf / med / peak.gflops;
  j["isa"] = peak.isa;
  j["precision"] = evn::precision_name(o.precision);  // what ran (bf16 falls back to fp32 without the kernel)
  j["precision_requested"] = a.precision;
  // The bf16 peak (VDPBF16PS) is twice the fp32 FMA peak on this CPU (PERF.md): the bound for bf16 runs.
  j["peak_gflops_bf16"] = 2 * peak.gflops;
  j["max_rss_bytes"] = max_rss_bytes();
  if (a.json) {
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("train step  batch %lld  %lldx%lld  threads %d\n", static_cast<long long>(a.batch),
                static_cast<long long>(a.height), static_cast<long long>(a.width), evn::num_threads());
    std::printf("  precision %s   median %.4f s/step   %.1f GFLOP/step   %.1f GFLOP/s   %.1f%% of %.0f GFLOP/s fp32 peak"
                "   max RSS %.2f GB\n", evn::precision_name(o.precision), med, gf, gf / med,
                100.0 * gf / med / peak.gflops, peak.gflops, max_rss_bytes() / 1e9);
  }
  return 0;
}

int run_voxel_bench(int64_t n, int w, int h, int repeats, int threads, bool json) {
  apply_threads(threads);
  // Uniform random events, time-sorted: the same distribution bench/compare_numpy_voxel.py uses.
  const evn::events::EventStream e = evn::events::uniform_random_events(static_cast<size_t>(n), w, h, 7);
  evn::events::VoxelGridOptions o;
  evn::events::voxel_grid(e, o);  // warm-up
  std::vector<double> secs;
  for (int r = 0; r < repeats; ++r) {
    auto t0 = std::chrono::steady_clock::now();
    evn::Tensor g = evn::events::voxel_grid(e, o);
    secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  const double med = median(secs);
  nlohmann::ordered_json j;
  j["benchmark"] = "voxel_grid";
  j["events"] = n;
  j["width"] = w;
  j["height"] = h;
  j["bins"] = o.bins;
  j["threads"] = evn::num_threads();
  j["seconds"] = med;
  j["mev_per_s"] = static_cast<double>(n) / med * 1e-6;
  if (json) std::printf("%s\n", j.dump().c_str());
  else std::printf("voxel grid %lld events %dx%d: %.4f s median, %.1f Mev/s\n", static_cast<long long>(n), w, h, med,
                   static_cast<double>(n) / med * 1e-6);
  return 0;
}

int run_selfcheck(int steps, int64_t batch, int64_t hw, int threads, uint64_t seed, const std::string& precision) {
  apply_threads(threads);
  std::printf("EvNexus engine self-check: event-branch stack (17 -> 65 + 256, BN train mode), AdamW\n");
  const evn::PeakResult peak = evn::measure_fma_peak(evn::num_threads(), 0.15, 3);
  std::printf("machine fp32 FMA peak (%s): %.0f GFLOP/s on %d threads, %.0f GFLOP/s on 1\n", peak.isa,
              peak.gflops, evn::num_threads(), peak.gflops_1t);
  evn::train::SyntheticStepOptions o;
  o.batch = batch;
  o.height = hw;
  o.width = hw;
  o.seed = seed;
  o.precision = evn::effective_precision(evn::parse_precision(precision, "--precision"));
  evn::train::SyntheticStep s(o);
  std::printf("convolution precision: %s\n", evn::precision_name(o.precision));
  std::printf("parameters: %lld trainable; batch %lld x 17 x %lld x %lld, %.2f GFLOP per step\n",
              static_cast<long long>(s.model().parameter_count()), static_cast<long long>(batch),
              static_cast<long long>(hw), static_cast<long long>(hw), s.train_gflop());
  std::printf("%6s %12s %10s\n", "step", "loss", "s/step");
  std::vector<double> secs, losses;
  for (int i = 0; i < steps; ++i) {
    auto t0 = std::chrono::steady_clock::now();
    const double loss = s.step();
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    losses.push_back(loss);
    if (i > 0) secs.push_back(dt);
    if (i < 5 || i % 5 == 4 || i == steps - 1) std::printf("%6d %12.6f %10.4f\n", i, loss, dt);
    std::fflush(stdout);
  }
  const double med = median(secs);
  std::printf("steps/s %.2f   %.1f GFLOP/s   %.1f%% of measured peak\n", 1.0 / med, s.train_gflop() / med,
              100.0 * s.train_gflop() / med / peak.gflops);
  const bool falling = losses.back() < 0.5 * losses.front();
  std::printf("loss %.4f -> %.4f: %s\n", losses.front(), losses.back(),
              falling ? "falling (OK)" : "NOT falling enough (FAIL)");
  return falling ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"EvNexus: event-camera to image feature matching on CPUs"};
  app.require_subcommand(1);

  auto* sc = app.add_subcommand("selfcheck", "Train the event-branch stack on a fixed synthetic batch; "
                                             "print the loss falling, steps/s and GFLOP/s vs the measured peak");
  int sc_steps = 40, sc_threads = 0;
  int64_t sc_batch = 2, sc_size = 64;
  uint64_t sc_seed = 0;
  sc->add_option("--steps", sc_steps, "training steps")->check(CLI::Range(2, 100000));
  sc->add_option("--batch", sc_batch, "batch size")->check(CLI::Range(1, 4096));
  sc->add_option("--size", sc_size, "input height = width (multiple of 8)")->check(CLI::Range(8, 8192));
  sc->add_option("--threads", sc_threads, "threads (default: all cores)");
  sc->add_option("--seed", sc_seed, "random seed");
  std::string sc_precision = "fp32";
  sc->add_option("--precision", sc_precision, "convolution GEMM precision: fp32 | bf16 (bf16 operands, fp32 accumulation)");

  auto* bench = app.add_subcommand("bench", "Benchmarks");
  bench->require_subcommand(1);
  auto* step = bench->add_subcommand("step", "Time forward + loss + backward + AdamW of the event branch");
  StepArgs sa;
  step->add_option("--batch", sa.batch, "batch size")->check(CLI::Range(1, 4096));
  step->add_option("--height", sa.height, "input height (multiple of 8)")->check(CLI::Range(8, 8192));
  step->add_option("--width", sa.width, "input width (multiple of 8)")->check(CLI::Range(8, 8192));
  step->add_option("--steps", sa.steps, "timed steps (after one warm-up step)")->check(CLI::Range(1, 100000));
  step->add_option("--threads", sa.threads, "threads (default: all cores)");
  step->add_option("--seed", sa.seed, "random seed");
  step->add_option("--precision", sa.precision, "convolution GEMM precision: fp32 | bf16 (bf16 operands, fp32 accumulation)");
  step->add_flag("--json", sa.json, "print one JSON object");

  int rc = 0;
  evn::tools::add_events_commands(app, rc);
  evn::tools::add_simulate_command(app, rc);
  evn::tools::add_photos_command(app, rc);
  evn::tools::add_train_command(app, rc);
  evn::tools::add_adaptation_command(app, rc);
  evn::tools::add_eval_homography_command(app, rc);
  evn::tools::add_model_commands(app, rc);
  evn::tools::add_infer_bench(bench, rc);
  evn::tools::add_convergence_bench(bench, rc);
  evn::tools::add_eval_command(app, rc);

  try {
    auto* vb = bench->add_subcommand("voxel", "Time the 16-bin voxel grid (+ mask) on uniform random events");
  int64_t vb_events = 1000000;
  int vb_w = 346, vb_h = 260, vb_rep = 5, vb_threads = 0;
  bool vb_json = false;
  vb->add_option("--events", vb_events, "number of events")->check(CLI::Range(int64_t{1}, int64_t{1} << 31));
  vb->add_option("--width", vb_w, "sensor width")->check(CLI::Range(1, 65535));
  vb->add_option("--height", vb_h, "sensor height")->check(CLI::Range(1, 65535));
  vb->add_option("--repeats", vb_rep, "timed repeats (median)")->check(CLI::Range(1, 1000));
  vb->add_option("--threads", vb_threads, "threads (default: all cores)");
  vb->add_flag("--json", vb_json, "print one JSON object");

  CLI11_PARSE(app, argc, argv);  // subcommand callbacks (events ...) run inside parse
    if (*sc) return run_selfcheck(sc_steps, sc_batch, sc_size, sc_threads, sc_seed, sc_precision);
    if (*step) return run_step_bench(sa);
    if (*vb) return run_voxel_bench(vb_events, vb_w, vb_h, vb_rep, vb_threads, vb_json);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "evnexus: %s\n", e.what());
    return 2;
  }
  return rc;
}
