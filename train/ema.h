#pragma once
// Exponential moving average of a module's parameters (the self-distillation teacher):
//   teacher = m * teacher + (1 - m) * student, applied from `start_step` on; before that the
//   teacher keeps its initial weights (METHOD.md A6). Float buffers (BN running stats) are averaged
//   the same way, so they stay consistent with the teacher's weights: copying the student's, as this
//   did until 2026-12-24, paired ~initial weights with the student's statistics and halved the
//   teacher's matches within 100 steps of start_step. Int buffers (BN batch counts) are copied.
#include "nn/module.h"

namespace evn::train {

struct EmaOptions {
  double momentum = 0.999;
  long start_step = 0;
  void check() const;
};

class Ema {
 public:
  // teacher and student must have the same structure; the teacher is usually a copy of the student.
  Ema(nn::Module& teacher, nn::Module& student, EmaOptions o);
  // Call after each optimizer step with the number of steps taken so far; true when it changed the
  // teacher (from start_step on).
  bool update(long step);
  const EmaOptions& options() const { return o_; }

 private:
  nn::Module& teacher_;
  nn::Module& student_;
  EmaOptions o_;
};

}  // namespace evn::train
