#pragma once
// Stage 2, epipolar-guided self-distillation (METHOD.md A6, the paper's Sec. 3.4). Per sample: an
// event slice E (a crop of the event sensor) and a frame I of the same sequence at another time;
// the EMA teacher event branch sees E, the student sees E^H (raw event coordinates warped by a
// random homography H on the crop, events leaving it dropped); the frozen SuperPoint sees I.
// Pseudo labels: teacher MNN matches (E, I) kept when the student's MNN matches (E^H, I) hold an
// image keypoint within th_i of the teacher's and H e_t lies within th_e of the student's event
// keypoint matched to it, and H e_t falls on the student's (3x3-dilated) event mask. Confidence
// C = exp(-Sampson distance in pixels) to the fundamental matrix fitted by RANSAC on all teacher
// matches. Loss = sum_i C_i (|S_s(p_i) - S_I,i| + 1 - d_s(p_i).d_I,i + max(0, d_s(p_i).d_I,j - m))
// / (labels in the batch), p_i = H e_t,i, S_s and d_s bilinearly sampled from the student's score
// map and descriptor map, d_I,j the most similar other image descriptor (the hard negative).
// Coordinates: pixels, integer values at pixel centres; event points in crop coordinates.

#include <Eigen/Core>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>

#include "autograd/var.h"
#include "events/voxel_grid.h"
#include "geometry/homography.h"
#include "nn/event_branch.h"
#include "nn/inference.h"
#include "nn/keypoints.h"
#include "nn/superpoint.h"
#include "train/ema.h"
#include "train/pose_tasks.h"
#include "train/target_data.h"
#include "train/trainer.h"

namespace evn::train {

nlohmann::ordered_json distill_config_defaults();

enum class DistillConfidence { kEpipolar, kNone, kDescriptor };  // "epipolar", "none", "descriptor"
DistillConfidence distill_confidence_from_name(const std::string& name);

struct DistillLabelOptions {
  double th_i = 1.5, th_e = 5.0;  // pixels (A6)
  DistillConfidence confidence = DistillConfidence::kEpipolar;
  double ransac_threshold = 1.0, ransac_confidence = 0.999;  // Sampson pixels
  void check() const;
};

// One sample's pseudo labels and what each filter kept.
struct PseudoLabels {
  std::vector<Eigen::Vector2d> points;  // p = H e_t, student (warped crop) pixels
  std::vector<int32_t> image_index;     // the matched image keypoint i
  std::vector<double> confidence;       // C_i
  int64_t teacher_matches = 0, student_matches = 0;
  int64_t kept_image = 0, kept_event = 0, kept_mask = 0;  // after th_i, then th_e, then the mask
  bool f_success = false;
  int64_t f_inliers = 0;
};

// teacher_events (crop pixels) and student_events (warped crop pixels) from the event branches,
// image from SuperPoint on the frame; H maps crop pixels to warped pixels; student_mask [h, w] is
// the student input's 3x3-dilated event mask. seed: RANSAC's.
PseudoLabels pseudo_labels(const nn::Features& teacher_events, const nn::Features& student_events,
                           const nn::Features& image, const Eigen::Matrix3d& H, const Tensor& student_mask,
                           const DistillLabelOptions& o, uint64_t seed);

template <class T>
struct DistillLossT {
  ag::VarT<T> total;           // scalar; 0 (no gradient) when the batch has no label
  double score = 0, desc = 0;  // confidence-weighted means of the two terms
  int64_t labels = 0;
};
using DistillLoss = DistillLossT<float>;
// logits [B, 65, h, w] and raw descriptors [B, D, h, w] of the student on the warped crops (8h x 8w
// pixels); labels[n] and image[n] per sample; margin: the hinge's (0.2). float for training,
// double for the gradcheck.
template <class T>
DistillLossT<T> distill_loss(const ag::VarT<T>& logits, const ag::VarT<T>& raw_desc, const std::vector<PseudoLabels>& labels,
                             const std::vector<const nn::Features*>& image, double margin);

// Where a self-distillation step's time goes, summed over train_step calls (seconds of wall time):
// the EMA teacher's forward and keypoints, the student's forward, both keypoint sets with the
// matching, checks and RANSAC, the loss, and the backward. The optimizer and the EMA update run
// outside train_step (their caller times them: `bench distill-step`).
struct DistillPhases {
  double teacher = 0, student_forward = 0, labels = 0, loss = 0, backward = 0;
  int64_t steps = 0;
};

class DistillStage : public Stage {
 public:
  // init: the pretrained event branch (student and EMA teacher start from it); image_teacher: the
  // frozen SuperPoint; *_provenance: what identifies them.
  DistillStage(const nlohmann::ordered_json& config, std::unique_ptr<nn::EventBranch> init,
               std::unique_ptr<nn::SuperPoint> image_teacher, nlohmann::ordered_json provenance);
  std::string architecture() const override { return "event"; }
  nn::Module& model() override { return *student_; }
  // Whoever may change the teacher's weights (the trainer's checkpoint restore, a caller of teacher())
  // marks its fast copy stale.
  nn::Module* ema_model() override { return teacher_stale_ = true, teacher_.get(); }
  void after_step(int64_t steps_done) override { teacher_stale_ |= ema_->update(static_cast<long>(steps_done)); }
  std::vector<std::string> loss_names() const override;
  std::vector<std::string> validation_names() const override { return PoseValidator::names(); }
  bool validates() const override { return validator_ != nullptr; }
  int64_t samples_per_step() const override { return batch_; }
  bool data_parallel() const override { return true; }
  std::unique_ptr<Batch> make_batch(int64_t step) const override;
  std::vector<double> train_step(const Batch& b) override;
  std::vector<double> validate() override;
  nlohmann::ordered_json provenance() const override { return provenance_; }
  const TargetSequences& data() const { return *data_; }
  nn::EventBranch& student() { return *student_; }
  nn::EventBranch& teacher() { return teacher_stale_ = true, *teacher_; }
  int64_t steps_per_epoch() const;
  const DistillPhases& phases() const { return phases_; }
  void reset_phases() { phases_ = {}; }

 private:
  // The frozen SuperPoint's features of frame j of sequence s, computed once (loader thread).
  std::shared_ptr<const nn::Features> image_features(int s, int64_t j) const;

  nlohmann::ordered_json provenance_;
  std::unique_ptr<TargetSequences> data_;
  int crop_w_ = 352, crop_h_ = 264;
  geometry::HomographySamplerOptions homography_;
  events::VoxelGridOptions voxel_;
  DistillLabelOptions labels_;
  nn::KeypointOptions keypoints_;
  double margin_ = 0.2;
  int64_t batch_ = 8;
  uint64_t seed_ = 0;
  Precision precision_ = Precision::kFp32;
  std::unique_ptr<nn::SuperPoint> image_teacher_;
  mutable std::unique_ptr<nn::FastSuperPoint> image_fast_;
  mutable std::mutex cache_mutex_;
  mutable std::map<std::pair<int, int64_t>, std::shared_ptr<const nn::Features>> cache_;
  std::unique_ptr<nn::EventBranch> student_, teacher_;
  std::unique_ptr<Ema> ema_;
  // The EMA teacher as the tape-free network that runs it: reloaded (buffers kept) when stale.
  std::unique_ptr<nn::FastEventBranch> teacher_fast_;
  bool teacher_stale_ = true;
  std::unique_ptr<PoseValidator> validator_;
  DistillPhases phases_;
};

}  // namespace evn::train
