#pragma once
// fp32 vs bf16 evidence on a fixed synthetic distillation task: a frozen, randomly initialised
// event branch (the "teacher", eval mode, logits sharpened x4) labels fresh random event inputs
// every step; a student event branch (BN in train mode) learns it with AdamW. Loss = soft-target
// KL over the 65-way cells + mean (1 - cosine) of the descriptors. Same seed, same inputs, same
// initial weights in both precisions: only the convolution GEMMs differ.
#include <functional>
#include <string>
#include <vector>

#include "core/precision.h"

namespace evn::train {

struct ConvergenceOptions {
  int steps = 1000;
  int64_t batch = 4, height = 64, width = 64;  // multiples of 8
  double event_density = 0.1;
  double lr = 1e-3;
  uint64_t seed = 0;
  int final_window = 50;  // "final loss" = mean of the last this-many steps (the inputs are fresh each step)
  void check() const;
};

// One run; on_step(step, loss) after every step (progress). Returns the loss of every step.
std::vector<double> run_distillation(const ConvergenceOptions& o, Precision p,
                                     const std::function<void(int, double)>& on_step = {});

struct LayerGradientError {
  std::string name;        // state_dict name of the parameter
  int64_t numel = 0;
  double relative = 0;     // ||g_bf16 - g_fp32|| / ||g_fp32|| at step 0
  double cosine = 0;       // cos(g_bf16, g_fp32)
};
// Per-parameter gradient error of bf16 against fp32 on the first batch, same initial weights.
std::vector<LayerGradientError> gradient_error_at_init(const ConvergenceOptions& o);

double final_loss(const std::vector<double>& losses, int window);

}  // namespace evn::train
