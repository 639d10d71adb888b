#pragma once
// Stage 1, label-agnostic pretraining (METHOD.md A5): the event branch (student, with the latent
// adapter) learns from the frozen SuperPoint teacher on aligned event/frame pairs. Each sample:
// voxel grid + mask of the 100 ms before the frame on the full sensor, then one synchronized random
// crop (256x256) and independent flips on both modalities; the teacher runs on the augmented frame
// (SuperPoint is not flip-equivariant). Loss = w_latent L2(adapter(features), relu(conv4b))
// + w_kl tau^2 KL(teacher || student) + w_hinge hardest-negative cosine hinge, all on cells with
// events (train/pretrain_losses.h). Validation: relative-pose AUC on a held-out task list.
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>

#include "events/voxel_grid.h"
#include "nn/event_branch.h"
#include "nn/inference.h"
#include "nn/superpoint.h"
#include "train/aligned_pairs.h"
#include "train/pose_tasks.h"
#include "train/trainer.h"

namespace evn::train {

nlohmann::ordered_json pretrain_config_defaults();

// The score term and the descriptor term of each objective: kKlHinge the method's (A5: KL, hinge),
// kEiNexusRegression B 3.1's (MSE, MAE), kKlRegression the KL with B 3.1's MAE (the paper's
// pretraining-ablation row 1).
enum class PretrainObjective { kKlHinge, kEiNexusRegression, kKlRegression };
// "kl-hinge", "einexus-regression", "kl-regression"
PretrainObjective pretrain_objective_from_name(const std::string& name);
inline bool uses_kl(PretrainObjective o) { return o != PretrainObjective::kEiNexusRegression; }
inline bool uses_hinge(PretrainObjective o) { return o == PretrainObjective::kKlHinge; }

// The pretraining objectives' weights and constants (config "loss"). kl_weight weights the score
// term and hinge_weight the descriptor term, whichever loss each is (MSE, MAE under B 3.1).
struct PretrainLossOptions {
  PretrainObjective objective = PretrainObjective::kKlHinge;
  int64_t max_pixels = 4096;  // einexus-regression: event pixels per image in the descriptor MAE
  bool latent = true;
  double latent_weight = 1, kl_weight = 1, hinge_weight = 1;
  double tau = 1, margin = 0.2;
  int radius = 1;
  void check() const;
};

// One batch as the objective sees it (the teacher's outputs already computed).
struct PretrainTargets {
  Tensor x;                         // [B, bins + 1, S, S] voxel grid + mask, augmented
  Tensor cell_mask;                 // [B, 1, S/8, S/8]: cells with an event pixel
  Tensor t_feat, t_logits, t_desc;  // teacher relu(conv4b) [B,128], logits [B,65], raw descriptors [B,256]
};
struct PretrainLosses {
  ag::Var total;
  double latent = 0, kl = 0, hinge = 0;  // kl, hinge: the score and descriptor terms, whichever objective
  // Each term unweighted (latent undefined when off) and the count its mean divides by (masked
  // cells, event pixels, sampled pixels): what a data-parallel rank needs for its share.
  ag::Var latent_term, score_term, desc_term;
  double latent_count = 0, score_count = 0, desc_count = 0;
  // The network's outputs, for anchored_loss (train/data_parallel.h).
  nn::EventBranchOutput out;
};
// The student's forward pass and the weighted stage-1 objective (backward is the caller's).
PretrainLosses pretrain_objective(nn::EventBranch& student, const PretrainTargets& b, const PretrainLossOptions& o);

class PretrainStage : public Stage {
 public:
  // teacher: the frozen SuperPoint (weights as the CLI resolved config "teacher"), its provenance.
  PretrainStage(const nlohmann::ordered_json& config, std::unique_ptr<nn::SuperPoint> teacher,
                nlohmann::ordered_json teacher_provenance);
  std::string architecture() const override { return "event"; }
  nn::Module& model() override { return *net_; }
  nn::EventBranch& net() { return *net_; }
  std::vector<std::string> loss_names() const override;
  std::vector<std::string> validation_names() const override { return PoseValidator::names(); }
  int64_t samples_per_step() const override { return batch_; }
  bool data_parallel() const override { return true; }
  std::unique_ptr<Batch> make_batch(int64_t step) const override;
  std::vector<double> train_step(const Batch& b) override;
  std::vector<double> validate() override;
  nlohmann::ordered_json provenance() const override { return provenance_; }
  const AlignedPairs& pairs() const { return *pairs_; }
  // Steps in one epoch over the pairs (the last partial batch rounds up).
  int64_t steps_per_epoch() const;

 private:
  nlohmann::ordered_json provenance_;
  std::unique_ptr<AlignedPairs> pairs_;
  int crop_ = 256;
  bool flips_ = true;
  events::VoxelGridOptions voxel_;
  PretrainLossOptions loss_;
  int64_t batch_ = 32;
  uint64_t seed_ = 0;
  Precision teacher_precision_ = Precision::kFp32;
  std::unique_ptr<nn::SuperPoint> teacher_;
  mutable std::unique_ptr<nn::FastSuperPoint> teacher_fast_;  // make_batch's (the loader thread's) teacher
  mutable std::mutex teacher_mutex_;
  std::unique_ptr<nn::EventBranch> net_;
  std::unique_ptr<PoseValidator> validator_;
};

}  // namespace evn::train
