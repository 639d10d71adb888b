#pragma once
// Learning-rate schedules. lr(step) for step = 0, 1, ... (the step about to be taken).
namespace evn::train {

struct CosineSchedule {
  double base_lr = 1e-3;
  double min_lr = 0.0;
  long total_steps = 1;
  long warmup_steps = 0;  // linear warm-up from base_lr/warmup to base_lr
  void check() const;
  // Warm-up: base * (step+1) / warmup; then min + (base - min) (1 + cos(pi s / S)) / 2 with
  // s = step - warmup, S = total - warmup (as PyTorch CosineAnnealingLR with T_max = S); after
  // the end it stays at min_lr.
  double lr(long step) const;
};

}  // namespace evn::train
