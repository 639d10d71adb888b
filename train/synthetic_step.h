#pragma once
// The engine's training step on a fixed synthetic batch: the event-branch stack (BN in train mode),
// a detector cross-entropy + descriptor cosine loss, backward and AdamW. Used by `evnexus
// selfcheck`, `evnexus bench step` and bench/ so all three time the same work.
#include <memory>
#include <vector>

#include "core/rng.h"
#include "nn/event_branch.h"
#include "train/optim.h"

namespace evn::train {

struct SyntheticStepOptions {
  int64_t batch = 2, height = 64, width = 64;  // height, width: multiples of 8
  double event_density = 0.1;                 // fraction of pixels with events
  double lr = 1e-3;
  uint64_t seed = 0;
  Precision precision = Precision::kFp32;     // convolution GEMMs (core/precision.h)
  void check() const;
};

class SyntheticStep {
 public:
  explicit SyntheticStep(const SyntheticStepOptions& o);
  double step();  // one forward + loss + backward + AdamW; returns the loss before the update
  double train_gflop() const;  // convolution GFLOP of one step
  nn::EventBranch& model() { return *model_; }
  const Tensor& input() const { return input_; }

 private:
  SyntheticStepOptions o_;
  Rng rng_;
  std::unique_ptr<nn::EventBranch> model_;
  std::unique_ptr<AdamW> opt_;
  Tensor input_, onehot_, target_desc_;
};

}  // namespace evn::train
