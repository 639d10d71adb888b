#pragma once
// Exponential moving average of a module's parameters (the self-distillation teacher):
//   teacher = m * teacher + (1 - m) * student, applied from `start_step` on; before that the
//   teacher keeps its initial weights (METHOD.md A6). Buffers (BN stats) are copied each update.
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
