// evnexus: the EvNexus command line. Subcommands:
//   demo        the main job end to end (tools/demo_cli.h)
//   selfcheck   the engine self-check (the engine trains: loss falls, GFLOP/s vs peak)
//   bench step  the stable training-step benchmark (JSON keys are public interface)
//   bench pretrain-step  the stage-1 step (student, KL + hinge + latent on cells with events, AdamW)
//   bench distill-step   the stage-2 step on real target recordings (both event branches, matching,
//                        RANSAC, losses, backward, AdamW, EMA)
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <sys/resource.h>

#include "core/cpu_peak.h"
#include "core/dist.h"
#include "core/parallel.h"
#include "core/precision.h"
#include "core/progress.h"
#include "events/voxel_grid.h"
#include "tools/convergence_cli.h"
#include "tools/demo_cli.h"
#include "tools/eval_cli.h"
#include "tools/events_cli.h"
#include "tools/model_cli.h"
#include "tools/simulate_cli.h"
#include "tools/train_cli.h"
#include "tools/homography_cli.h"
#include "nn/inference.h"
#include "nn/superpoint.h"
#include "train/optim.h"
#include "train/pretrain_losses.h"
#include "train/config.h"
#include "train/distill.h"
#include "train/pretrain_stage.h"
#include "autograd/ops.h"
#include "autograd/profile.h"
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
  std::string memory = "fast";
  bool json = false;
  bool profile = false;
};

// Peak resident set of this process so far (Linux reports ru_maxrss in KiB).
long long max_rss_bytes() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<long long>(u.ru_maxrss) * 1024;
}

// The ops of a step by total time (forward + backward, mean over the timed steps), and what ran
// outside them (loss glue between ops' backward, AdamW).
void print_op_profile(const std::vector<evn::ag::OpProfileRow>& prof, const std::vector<double>& secs) {
  const double steps = static_cast<double>(secs.size());
  double total = 0, in_ops = 0;
  for (double t : secs) total += t;
  total /= steps;
  std::vector<size_t> order(prof.size());
  for (size_t k = 0; k < prof.size(); ++k) {
    order[k] = k;
    in_ops += (prof[k].forward_s + prof[k].backward_s) / steps;
  }
  auto t = [&](size_t k) { return prof[k].forward_s + prof[k].backward_s; };
  std::stable_sort(order.begin(), order.end(), [&](size_t x, size_t y) { return t(x) > t(y); });
  std::printf("\n  per op (mean of %d steps; forward = since the previous op was recorded)\n", static_cast<int>(steps));
  std::printf("  %4s  %-26s %-20s %10s %10s %7s\n", "#", "op", "output", "fwd ms", "bwd ms", "share");
  double shown = 0;
  for (size_t i = 0; i < order.size(); ++i) {
    const size_t k = order[i];
    const double f = prof[k].forward_s / steps, b = prof[k].backward_s / steps;
    if (i >= 30 && f + b < 0.002 * total) break;
    shown += f + b;
    std::printf("  %4zu  %-26s %-20s %10.3f %10.3f %6.1f%%\n", k, prof[k].op.c_str(), evn::shape_str(prof[k].shape).c_str(), 1e3 * f,
                1e3 * b, 100 * (f + b) / total);
  }
  std::printf("  %4s  %-26s %-20s %21.3f %6.1f%%\n", "", "other ops", "", 1e3 * (in_ops - shown), 100 * (in_ops - shown) / total);
  std::printf("  %4s  %-26s %-20s %21.3f %6.1f%%\n", "", "outside ops (AdamW, ...)", "", 1e3 * (total - in_ops),
              100 * (total - in_ops) / total);
}

// The per-op rows of the timed steps as JSON (per step: the mean over them) and the time outside ops.
void add_op_profile_json(nlohmann::ordered_json& j, const std::vector<evn::ag::OpProfileRow>& prof,
                         const std::vector<double>& secs) {
  const double steps = static_cast<double>(secs.size());
  double total = 0, in_ops = 0;
  for (double t : secs) total += t;
  nlohmann::ordered_json rows = nlohmann::ordered_json::array();
  for (size_t k = 0; k < prof.size(); ++k) {
    const auto& r = prof[k];
    in_ops += r.forward_s + r.backward_s;
    rows.push_back({{"index", k}, {"op", r.op}, {"shape", r.shape}, {"forward_s", r.forward_s / steps},
                    {"backward_s", r.backward_s / steps}});
  }
  j["profile"] = rows;
  j["profile_outside_ops_s"] = (total - in_ops) / steps;
}

int run_step_bench(const StepArgs& a) {
  apply_threads(a.threads);
  evn::train::SyntheticStepOptions o;
  o.batch = a.batch;
  o.height = a.height;
  o.width = a.width;
  o.seed = a.seed;
  o.precision = evn::effective_precision(evn::parse_precision(a.precision, "--precision"));
  evn::ag::set_activation_memory(evn::ag::parse_activation_memory(a.memory, "--memory"));
  evn::train::SyntheticStep s(o);
  const evn::PeakResult peak = evn::measure_fma_peak(evn::num_threads(), 0.15, 3);
  s.step();  // warm-up: first-touch allocations and caches
  evn::reset_tensor_memory_peak();
  std::vector<double> secs, losses;
  evn::ag::set_op_profiling(a.profile);
  evn::Progress bar("bench step", a.steps, "steps");
  for (int i = 0; i < a.steps; ++i) {
    auto t0 = std::chrono::steady_clock::now();
    evn::ag::op_profile_mark();
    losses.push_back(s.step());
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
  j["losses"] = losses;  // each timed step's loss: two builds that change no bits print the same
  j["gflop_per_step"] = gf;
  j["gflops"] = gf / med;
  j["peak_gflops"] = peak.gflops;
  j["percent_of_peak"] = 100.0 * gf / med / peak.gflops;
  j["isa"] = peak.isa;
  j["precision"] = evn::precision_name(o.precision);  // what ran (bf16 falls back to fp32 without the kernel)
  j["precision_requested"] = a.precision;
  j["memory"] = a.memory;
  // The bf16 peak (VDPBF16PS) is twice the fp32 FMA peak on this CPU (PERF.md): the bound for bf16 runs.
  j["peak_gflops_bf16"] = 2 * peak.gflops;
  j["max_rss_bytes"] = max_rss_bytes();
  // Tensor storage live at once at worst in a timed step, and the allocations per step the block
  // cache could not serve whole (0 once the step repeats, in fast memory) with the fresh pages they took.
  const evn::TensorMemoryStats ms = evn::tensor_memory_stats();
  j["peak_tensor_bytes"] = ms.peak_live;
  j["allocation_misses_per_step"] = static_cast<double>(ms.misses) / std::max(1, a.steps);
  j["allocation_splits_per_step"] = static_cast<double>(ms.splits) / std::max(1, a.steps);
  j["allocation_moves_per_step"] = static_cast<double>(ms.moves) / std::max(1, a.steps);
  j["fresh_mb_per_step"] = static_cast<double>(ms.fresh_bytes) / (1 << 20) / std::max(1, a.steps);
  evn::ag::set_op_profiling(false);
  const std::vector<evn::ag::OpProfileRow> prof = evn::ag::op_profile();
  if (a.profile) add_op_profile_json(j, prof, secs);
  if (a.json) {
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("train step  batch %lld  %lldx%lld  threads %d\n", static_cast<long long>(a.batch),
                static_cast<long long>(a.height), static_cast<long long>(a.width), evn::num_threads());
    std::printf("  precision %s   median %.4f s/step   %.1f GFLOP/step   %.1f GFLOP/s   %.1f%% of %.0f GFLOP/s fp32 peak"
                "   max RSS %.2f GB\n", evn::precision_name(o.precision), med, gf, gf / med,
                100.0 * gf / med / peak.gflops, peak.gflops, max_rss_bytes() / 1e9);
    if (a.profile) print_op_profile(prof, secs);
  }
  return 0;
}

struct PretrainStepArgs {
  int64_t batch = 32, size = 256;
  int steps = 3, threads = 0;
  double density = 0.1;
  uint64_t seed = 0;
  std::string precision = "bf16";
  bool json = false;
  bool profile = false;
};

// The stage-1 training step as the trainer runs it, on synthetic targets: event pixels at
// `density` (voxel values N(0,1), mask 1), teacher features relu(N(0,1)), logits N(0,4),
// raw descriptors N(0,1), the cell mask from the event pixels. Timed: the student's
// forward, the three losses, backward and AdamW. The teacher's forward (the trainer's loader
// thread runs it beside the step) is timed on its own, per batch.
int run_pretrain_step_bench(const PretrainStepArgs& a) {
  apply_threads(a.threads);
  if (a.size % 8) evn::fail("bench", "--size ", a.size, " must be a multiple of 8");
  const evn::Precision prec = evn::effective_precision(evn::parse_precision(a.precision, "--precision"));
  evn::Rng rng(a.seed);
  const int64_t B = a.batch, S = a.size, Sc = S / 8;
  evn::train::PretrainTargets t;
  t.x = evn::Tensor({B, 17, S, S});
  evn::Tensor pm({B, 1, S, S});
  for (int64_t b = 0; b < B; ++b)
    for (int64_t p = 0; p < S * S; ++p)
      if (rng.uniform() < a.density) {
        for (int64_t c = 0; c < 16; ++c) t.x[(b * 17 + c) * S * S + p] = static_cast<float>(rng.normal());
        t.x[(b * 17 + 16) * S * S + p] = 1.f;
        pm[b * S * S + p] = 1.f;
      }
  t.cell_mask = evn::train::event_cell_mask(pm);
  t.t_feat = evn::Tensor({B, 128, Sc, Sc});
  t.t_logits = evn::Tensor({B, 65, Sc, Sc});
  t.t_desc = evn::Tensor({B, 256, Sc, Sc});
  for (int64_t i = 0; i < t.t_feat.numel(); ++i) t.t_feat[i] = std::max(0.f, static_cast<float>(rng.normal()));
  for (int64_t i = 0; i < t.t_logits.numel(); ++i) t.t_logits[i] = static_cast<float>(2 * rng.normal());
  for (int64_t i = 0; i < t.t_desc.numel(); ++i) t.t_desc[i] = static_cast<float>(rng.normal());
  evn::nn::EventBranchOptions eo;
  eo.latent_adapter = true;
  evn::nn::EventBranch net(eo, rng);
  net.set_precision(prec);
  net.train();
  evn::train::AdamOptions ao;
  ao.lr = 5e-4;
  ao.weight_decay = 1e-5;
  evn::train::Adam opt(net.trainable_parameters(), ao, true);
  const evn::train::PretrainLossOptions lo;
  auto step = [&] {
    opt.zero_grad();
    evn::train::PretrainLosses l = evn::train::pretrain_objective(net, t, lo);
    l.total.backward();
    opt.step();
    return l.total.value()[0];
  };
  const evn::PeakResult peak = evn::measure_fma_peak(evn::num_threads(), 0.15, 3);
  step();  // warm-up
  std::vector<double> secs;
  evn::ag::reset_op_profile();
  evn::ag::set_op_profiling(a.profile);
  evn::Progress bar("bench pretrain-step", a.steps, "steps");
  for (int i = 0; i < a.steps; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    evn::ag::op_profile_mark();
    step();
    secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    bar.update(i + 1);
  }
  evn::ag::set_op_profiling(false);
  const std::vector<evn::ag::OpProfileRow> prof = evn::ag::op_profile();
  // The teacher: SuperPoint's fast forward on each of the batch's grey crops.
  evn::nn::SuperPoint sp(rng);
  sp.eval();
  evn::nn::FastSuperPoint fsp(sp, prec);
  evn::Tensor img({1, S, S});
  for (int64_t i = 0; i < img.numel(); ++i) img[i] = static_cast<float>(rng.uniform());
  fsp.run(img);
  const auto t0 = std::chrono::steady_clock::now();
  for (int64_t b = 0; b < B; ++b) fsp.run(img);
  const double teacher = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double med = median(secs), gf = net.train_flops(B, S, S) / 1e9;
  nlohmann::ordered_json j;
  j["benchmark"] = "pretrain_step";
  j["batch"] = B;
  j["size"] = S;
  j["density"] = a.density;
  j["steps"] = a.steps;
  j["threads"] = evn::num_threads();
  j["precision"] = evn::precision_name(prec);
  j["precision_requested"] = a.precision;
  j["seconds_per_step"] = med;
  j["seconds_all"] = secs;
  j["teacher_seconds_per_batch"] = teacher;
  j["gflop_per_step"] = gf;
  j["gflops"] = gf / med;
  j["peak_gflops"] = peak.gflops;
  j["peak_gflops_bf16"] = 2 * peak.gflops;
  j["max_rss_bytes"] = max_rss_bytes();
  if (a.profile) add_op_profile_json(j, prof, secs);
  if (a.json) {
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("pretrain step  batch %lld  %lldx%lld  density %.2f  threads %d  precision %s\n", static_cast<long long>(B),
                static_cast<long long>(S), static_cast<long long>(S), a.density, evn::num_threads(),
                evn::precision_name(prec));
    std::printf("  median %.3f s/step   %.1f GFLOP (convolutions)   %.1f GFLOP/s   teacher %.3f s/batch   max RSS %.2f GB\n",
                med, gf, gf / med, teacher, max_rss_bytes() / 1e9);
    if (a.profile) print_op_profile(prof, secs);
  }
  return 0;
}

struct DistillStepArgs {
  std::string data, init, teacher, precision = "bf16";
  int64_t batch = 8, height = 264, width = 352;
  int steps = 3, threads = 0;
  bool json = false;
};

// The stage-2 step as the trainer runs it, on batches of real target recordings (`--data`): the EMA
// teacher's forward and keypoints, the student's forward and keypoints, both MNN matchings, the
// consistency checks, RANSAC F, the losses, backward, grad-norm clip, AdamW and the EMA update.
// The loader's work (events, crop, warp, voxel grids; the image teacher, cached per frame) is
// timed on its own: the trainer runs it beside the step.
int run_distill_step_bench(const DistillStepArgs& a) {
  apply_threads(a.threads);
  using json = nlohmann::ordered_json;
  json user;
  user["batch"] = a.batch;
  user["precision"] = a.precision;
  user["data"]["roots"] = json::array({a.data});
  user["data"]["crop"] = json::array({a.height, a.width});
  user["ema"]["start_step"] = 0;  // the EMA update is part of the step from the start
  user["validation"]["tasks"] = "";  // no validation
  const json cfg = evn::train::merge_config(evn::train::distill_config_defaults(), user, "bench distill-step");
  nlohmann::json tprov, iprov;
  auto teacher = evn::tools::load_superpoint_weights(a.teacher, &tprov);
  std::unique_ptr<evn::nn::EventBranch> init;
  std::string init_name = a.init;
  if (init_name.empty()) {
    try {
      init_name = evn::tools::default_event_weights();
    } catch (const evn::Error&) {
      init_name = "random";  // no shipped branch yet: a random one (fewer matches, so less matching work)
    }
  }
  if (init_name == "random") {
    evn::Rng rng(1);
    init = std::make_unique<evn::nn::EventBranch>(evn::nn::EventBranchOptions{}, rng);
  } else {
    init = evn::tools::load_event_branch_weights(init_name, &iprov);
  }
  evn::train::DistillStage st(cfg, std::move(init), std::move(teacher), json::object());
  const evn::Precision prec = evn::effective_precision(evn::parse_precision(a.precision, "--precision"));
  st.model().set_precision(prec);
  st.model().train();
  evn::train::AdamOptions ao;
  ao.lr = 1e-4;
  ao.weight_decay = 1e-4;
  evn::train::Adam opt(st.model().trainable_parameters(), ao, true);
  std::vector<std::unique_ptr<evn::train::Stage::Batch>> batches;
  std::vector<double> loader;
  for (int i = 0; i <= a.steps; ++i) {  // the first fills the image cache for its frames
    const auto t0 = std::chrono::steady_clock::now();
    batches.push_back(st.make_batch(i));
    loader.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  double labels = 0, teacher_matches = 0, optimizer_s = 0, ema_s = 0;
  auto step = [&](int i) {
    opt.zero_grad();
    const std::vector<double> l = st.train_step(*batches[static_cast<size_t>(i)]);
    const auto t0 = std::chrono::steady_clock::now();
    evn::train::clip_grad_norm(opt.params(), 1.0);
    opt.step();
    const auto t1 = std::chrono::steady_clock::now();
    st.after_step(i + 1);
    optimizer_s += std::chrono::duration<double>(t1 - t0).count();
    ema_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
    teacher_matches += l[3];
    labels += l[7];
  };
  const evn::PeakResult peak = evn::measure_fma_peak(evn::num_threads(), 0.15, 3);
  step(0);  // warm-up
  teacher_matches = labels = optimizer_s = ema_s = 0;
  st.reset_phases();
  std::vector<double> secs;
  evn::Progress bar("bench distill-step", a.steps, "steps");
  for (int i = 1; i <= a.steps; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    step(i);
    secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    bar.update(i);
  }
  // GFLOP: the student's training convolutions, the work PyTorch's side of the comparison does too;
  // the EMA teacher's forward is reported beside it.
  const double med = median(secs), gf = st.student().train_flops(a.batch, a.height, a.width) / 1e9;
  json j;
  j["benchmark"] = "distill_step";
  j["data"] = a.data;
  j["init"] = init_name;
  j["batch"] = a.batch;
  j["height"] = a.height;
  j["width"] = a.width;
  j["steps"] = a.steps;
  j["threads"] = evn::num_threads();
  j["precision"] = evn::precision_name(prec);
  j["seconds_per_step"] = med;
  j["seconds_all"] = secs;
  j["loader_seconds_per_batch"] = median(std::vector<double>(loader.begin() + 1, loader.end()));
  j["loader_seconds_first_batch"] = loader.front();
  j["teacher_matches_per_sample"] = teacher_matches / a.steps;
  j["labels_per_sample"] = labels / a.steps;
  j["gflop_per_step"] = gf;
  j["teacher_gflop_per_step"] = st.teacher().forward_flops(a.batch, a.height, a.width) / 1e9;
  j["gflops"] = gf / med;
  j["peak_gflops"] = peak.gflops;
  j["peak_gflops_bf16"] = 2 * peak.gflops;
  j["max_rss_bytes"] = max_rss_bytes();
  // Seconds per step by phase (means over the timed steps; their sum is the step but for the
  // zero_grad and the timing itself).
  const evn::train::DistillPhases& ph = st.phases();
  const double n = static_cast<double>(std::max<int64_t>(ph.steps, 1));
  const std::vector<std::pair<const char*, double>> phases = {
      {"teacher", ph.teacher / n}, {"student_forward", ph.student_forward / n}, {"labels", ph.labels / n},
      {"loss", ph.loss / n},       {"backward", ph.backward / n},               {"optimizer", optimizer_s / n},
      {"ema", ema_s / n}};
  for (const auto& [name, sec] : phases) j["phases"][name] = sec;
  if (a.json) {
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("distill step  batch %lld  %lldx%lld  threads %d  precision %s  init %s\n", static_cast<long long>(a.batch),
                static_cast<long long>(a.height), static_cast<long long>(a.width), evn::num_threads(),
                evn::precision_name(prec), init_name.c_str());
    std::printf("  median %.3f s/step   %.1f GFLOP (student convolutions)   %.1f GFLOP/s   loader %.3f s/batch (first %.2f s)   "
                "%.1f teacher matches, %.1f labels per sample   max RSS %.2f GB\n",
                med, gf, gf / med, j["loader_seconds_per_batch"].get<double>(), loader.front(),
                teacher_matches / a.steps, labels / a.steps, max_rss_bytes() / 1e9);
    std::printf("  phases (s/step, mean):");
    for (const auto& [name, sec] : phases) std::printf("  %s %.3f", name, sec);
    std::printf("\n");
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
  evn::dist::init(&argc, &argv);  // under mpirun: this process is one rank (core/dist.h)
  evn::keep_heap_resident();  // training loops reuse their small blocks' pages (core/tensor.h)
  if (!evn::dist::is_root()) evn::Progress::set_silent(true);  // rank 0 shows the job's progress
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
  step->add_option("--memory", sa.memory, "activation memory: fast (default) | lean (each activation held once, bf16 at about fast's speed)")
      ->capture_default_str();
  step->add_flag("--json", sa.json, "print one JSON object");
  step->add_flag("--profile", sa.profile, "time every op of the step, forward and backward (a table; \"profile\" in JSON)");
  auto* pstep = bench->add_subcommand("pretrain-step", "Time the stage-1 pretraining step (student forward, KL + hinge + "
                                      "latent losses, backward, AdamW) on synthetic targets, and the teacher per batch");
  PretrainStepArgs pa;
  pstep->add_option("--batch", pa.batch, "batch size")->check(CLI::Range(1, 4096))->capture_default_str();
  pstep->add_option("--size", pa.size, "crop height = width (multiple of 8)")->check(CLI::Range(16, 4096))->capture_default_str();
  pstep->add_option("--steps", pa.steps, "timed steps (after one warm-up step)")->check(CLI::Range(1, 100000))->capture_default_str();
  pstep->add_option("--density", pa.density, "fraction of pixels with events")->check(CLI::Range(0.0, 1.0))->capture_default_str();
  pstep->add_option("--threads", pa.threads, "threads (default: all cores)");
  pstep->add_option("--seed", pa.seed, "random seed");
  pstep->add_option("--precision", pa.precision, "fp32 | bf16")->capture_default_str();
  pstep->add_flag("--json", pa.json, "print one JSON object");
  pstep->add_flag("--profile", pa.profile, "time every op of the step, forward and backward (a table; \"profile\" in JSON)");

  auto* dstep = bench->add_subcommand("distill-step", "Time the stage-2 self-distillation step (both event branches, "
                                      "matching, consistency checks, RANSAC, losses, backward, AdamW, EMA) on target recordings");
  DistillStepArgs da;
  dstep->add_option("--data", da.data, "target recordings (TUM-VIE or MVSEC layout), e.g. from evnexus simulate --rig tumvie")
      ->required();
  dstep->add_option("--init", da.init, "event branch weights (default: the shipped pretrained branch, else a random one; "
                    "'random' forces it)");
  dstep->add_option("--teacher", da.teacher, "SuperPoint weights (default: the shipped teacher)");
  dstep->add_option("--batch", da.batch, "batch size")->check(CLI::Range(1, 4096))->capture_default_str();
  dstep->add_option("--height", da.height, "crop height (multiple of 8)")->check(CLI::Range(16, 4096))->capture_default_str();
  dstep->add_option("--width", da.width, "crop width (multiple of 8)")->check(CLI::Range(16, 4096))->capture_default_str();
  dstep->add_option("--steps", da.steps, "timed steps (after one warm-up step)")->check(CLI::Range(1, 100000))->capture_default_str();
  dstep->add_option("--threads", da.threads, "threads (default: all cores)");
  dstep->add_option("--precision", da.precision, "fp32 | bf16")->capture_default_str();
  dstep->add_flag("--json", da.json, "print one JSON object");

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
  evn::tools::add_eval_curves_command(app, rc);
  evn::tools::add_demo_command(app, rc);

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
    if (*pstep) return run_pretrain_step_bench(pa);
    if (*dstep) return run_distill_step_bench(da);
    if (*vb) return run_voxel_bench(vb_events, vb_w, vb_h, vb_rep, vb_threads, vb_json);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "evnexus: %s%s\n", evn::dist::size() > 1 ? (evn::dist::describe() + ": ").c_str() : "", e.what());
    if (evn::dist::size() > 1) evn::dist::abort_all(2);  // the other ranks would wait for this one forever
    return 2;
  }
  return rc;
}
