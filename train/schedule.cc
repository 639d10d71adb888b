#include "train/schedule.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"

namespace evn::train {

void CosineSchedule::check() const {
  if (!(base_lr >= 0) || !(min_lr >= 0) || min_lr > base_lr || total_steps < 1 || warmup_steps < 0 ||
      warmup_steps >= total_steps)
    fail("CosineSchedule", "invalid base_lr=", base_lr, " min_lr=", min_lr, " total_steps=", total_steps,
         " warmup_steps=", warmup_steps, " (need 0 <= min <= base, 0 <= warmup < total)");
}

double CosineSchedule::lr(long step) const {
  if (step < warmup_steps) return base_lr * static_cast<double>(step + 1) / static_cast<double>(warmup_steps);
  const double S = static_cast<double>(total_steps - warmup_steps);
  const double s = std::min(static_cast<double>(step - warmup_steps), S);
  return min_lr + (base_lr - min_lr) * 0.5 * (1 + std::cos(M_PI * s / S));
}

}  // namespace evn::train
