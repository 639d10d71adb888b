#pragma once
// Training checkpoints in one safetensors file (atomic write): "model." state_dict,
// "optim." optimizer state, "ema." teacher state_dict (optional), "rng" and "step".
// Resuming restores all of it, so a resumed run repeats the uninterrupted one bit for bit.
#include <map>
#include <string>

#include "core/rng.h"
#include "nn/module.h"
#include "train/optim.h"

namespace evn::train {

struct TrainState {
  nn::Module* model = nullptr;
  Optimizer* optimizer = nullptr;
  nn::Module* ema_teacher = nullptr;  // optional
  Rng* rng = nullptr;
  long step = 0;
};

// metadata: free-form; "format" and "evnexus_version" are set here, and "recipe_sha1" when a
// "recipe" (the training configuration as canonical JSON) is given.
void save_checkpoint(const std::string& path, const TrainState& s,
                     const std::map<std::string, std::string>& metadata = {});
// Fills the given objects; returns the step. Errors name the file and the missing key.
long load_checkpoint(const std::string& path, TrainState& s, std::map<std::string, std::string>* metadata = nullptr);

}  // namespace evn::train
