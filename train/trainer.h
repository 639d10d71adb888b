#pragma once
// The trainer every stage shares (`evnexus train STAGE --config C.json --run DIR`). A run directory
// holds config.json (the resolved config, every default written out), log.csv, checkpoint.safetensors
// (atomic; every `checkpoint_every` steps, at the end, and on SIGINT/SIGTERM), best.safetensors
// (the model at the best validation figure) and whatever curves the caller redraws. Starting on a
// directory that has a checkpoint resumes it exactly: same weights, optimizer moments, RNG and
// step, so the resumed run ends on the bytes an uninterrupted one would.
//
// Batches are pure functions of (config, step), so the loader builds step k + 1 on another thread
// while step k trains, without changing a bit of the result.
//
// Under `mpirun -n R` (a stage with data_parallel()), every rank runs this loop on its shard of
// each batch (train/data_parallel.h); rank 0 alone writes the run directory (which all ranks must
// see: one machine or a shared file system) and shows progress. Every rank validates (the pose
// validation deals its tasks round the ranks), and rank 0's figures are sent to the others. A stop signal on any rank stops all at the same step. The
// checkpoint does not depend on R: a run resumes with any number of ranks.
#include <atomic>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/rng.h"
#include "train/data_parallel.h"
#include "nn/module.h"
#include "train/optim.h"

namespace evn::train {

// Keys every stage's config has (the stage adds its own "data" / "validation" / ... objects).
nlohmann::ordered_json common_config_defaults(const std::string& stage);

class Stage {
 public:
  struct Batch {
    virtual ~Batch() = default;
  };
  virtual ~Stage() = default;
  virtual std::string architecture() const = 0;  // weights metadata: "superpoint", "event"
  virtual nn::Module& model() = 0;
  virtual std::vector<std::string> loss_names() const = 0;        // the first is the total
  virtual std::vector<std::string> validation_names() const = 0;  // the first picks best.safetensors (higher is better)
  virtual int64_t samples_per_step() const = 0;
  // The batch of training step `step` (0-based): a pure function of the config and the step, called
  // on the loader thread; it must not touch the model.
  virtual std::unique_ptr<Batch> make_batch(int64_t step) const = 0;
  // Forward and backward on the batch (gradients accumulate into the model); returns the losses.
  virtual std::vector<double> train_step(const Batch& b) = 0;
  virtual std::vector<double> validate() = 0;
  // false: no held-out set configured; the trainer never validates (no best.safetensors), and the
  // run's result is final.safetensors.
  virtual bool validates() const { return true; }
  // What the weights were made from beyond the config (earlier stages' recipes, label sets),
  // recorded under "provenance" in best.safetensors' recipe.
  virtual nlohmann::ordered_json provenance() const { return nlohmann::ordered_json::object(); }
  // A second model the run carries (self-distillation's EMA teacher): saved in and restored from the
  // checkpoint under "ema.", so a resumed run continues it exactly.
  virtual nn::Module* ema_model() { return nullptr; }
  // Called after each optimizer step with the number of steps taken so far (the EMA update).
  virtual void after_step(int64_t /*steps_done*/) {}
  // Data parallel (`mpirun -n R`, train/data_parallel.h): a stage that can train a shard of each
  // global batch says so here. The trainer sets the shard before the first batch; make_batch then
  // builds only the shard's samples, and train_step backpropagates the rank's share of the global
  // batch's loss and returns the global batch's figures (the same on every rank).
  virtual bool data_parallel() const { return false; }
  void set_shard(const Shard& s) { shard_ = s; }
  const Shard& shard() const { return shard_; }

 protected:
  Shard shard_;
};

struct TrainerOptions {
  std::string run_dir;
  bool force_new = false;  // start over on a directory that holds another run
  bool progress = true;
  // Called after each log row and validation with the run directory (the CLI redraws curves).
  std::function<void(const std::string& run_dir)> on_log;
  void check() const;
};

struct TrainResult {
  int64_t start_step = 0, end_step = 0;
  bool interrupted = false;  // stopped by SIGINT/SIGTERM (checkpoint written)
  double best = 0;
  std::vector<double> last_validation;
  double wall_seconds = 0;  // training wall time over all sessions of the run
};

// Runs (or resumes) `stage` under the resolved `config` (common_config_defaults + the stage's).
TrainResult run_training(Stage& stage, const nlohmann::ordered_json& config, const TrainerOptions& o);

// Set by SIGINT / SIGTERM while run_training is active.
std::atomic<int>& stop_signal();

}  // namespace evn::train
