#pragma once
// fp32 vs bf16 evidence on a fixed synthetic distillation task: a frozen, randomly initialised
// event branch (the "teacher": BN statistics calibrated on 20 batches, then eval mode; logits
// sharpened x4) labels fresh random event inputs every step; a student event branch (BN in train
// mode) learns it with AdamW. Loss = soft-target KL over the 65-way cells + mean (1 - cosine) of
// the descriptors. Every `eval_every` steps the student is scored (eval mode, fp32 teacher
// targets) on a fixed held-out set: the final loss is that score at the last step, free of the
// batch-to-batch noise of the training loss. Same seed, same inputs, same initial weights in
// both precisions: only the convolution GEMMs differ.
#include <functional>
#include <string>
#include <vector>

#include "core/precision.h"

namespace evn::train {

struct ConvergenceOptions {
  int steps = 1000;
  int64_t batch = 4, height = 64, width = 64;  // multiples of 8
  double event_density = 0.1;
  double lr = 3e-4;
  uint64_t seed = 0;
  int eval_every = 50;     // held-out evaluation period (and at the last step)
  int64_t eval_batch = 16;  // held-out samples
  void check() const;
};

struct ConvergenceRun {
  std::vector<double> train_loss;               // every step, before the update
  std::vector<std::pair<int, double>> eval_loss;  // (step after which it was scored, held-out loss)
  double final_loss() const { return eval_loss.back().second; }
};

// One run; on_step(step, loss) after every step (progress).
ConvergenceRun run_distillation(const ConvergenceOptions& o, Precision p,
                                const std::function<void(int, double)>& on_step = {});

struct LayerGradientError {
  std::string name;        // state_dict name of the parameter
  int64_t numel = 0;
  double relative = 0;     // ||g_bf16 - g_fp32|| / ||g_fp32|| at step 0
  double cosine = 0;       // cos(g_bf16, g_fp32)
};
// Per-parameter gradient error of bf16 against fp32 on the first batch, same initial weights.
std::vector<LayerGradientError> gradient_error_at_init(const ConvergenceOptions& o);

}  // namespace evn::train
