#pragma once
// SuperPoint training (METHOD.md A4.3): encoder + both heads on (image, homography-warped image)
// pairs from a homographic-adaptation label set. Loss = detector cross-entropy on both images +
// lambda_loss * descriptor hinge loss: for cells (i, j) of image 1 and (k, l) of image 2,
// s = 1 when H maps cell centre (i, j) within `cell_distance` px of (k, l);
// l = lambda_d s max(0, m_p - d.d') + (1 - s) max(0, d.d' - m_n), averaged over the valid pairs.
// Validation: homography estimation on held-out photographs (train/homography_eval.h).
#include <memory>
#include <nlohmann/json.hpp>
#include <vector>

#include "geometry/homography.h"
#include "nn/superpoint.h"
#include "train/homographic_adaptation.h"
#include "train/homography_eval.h"
#include "train/magicpoint.h"
#include "train/trainer.h"

namespace evn::train {

nlohmann::ordered_json superpoint_config_defaults();

struct DescriptorLossOptions {
  double lambda_d = 250, positive_margin = 1, negative_margin = 0.2, cell_distance = 7.5;
};
// The correspondence mask s [P1, P2] (row-major) for Hc x Wc cells under H (x2 = H x1).
std::vector<float> cell_correspondence(const Eigen::Matrix3d& H, int Hc, int Wc, double distance);

class SuperPointStage : public Stage {
 public:
  explicit SuperPointStage(const nlohmann::ordered_json& config);
  std::string architecture() const override { return "superpoint"; }
  nn::Module& model() override { return *net_; }
  nn::SuperPoint& net() { return *net_; }
  std::vector<std::string> loss_names() const override { return {"loss", "detector", "descriptor"}; }
  std::vector<std::string> validation_names() const override;
  int64_t samples_per_step() const override { return batch_; }
  bool data_parallel() const override { return true; }
  std::unique_ptr<Batch> make_batch(int64_t step) const override;
  std::vector<double> train_step(const Batch& b) override;
  std::vector<double> validate() override;
  nlohmann::ordered_json provenance() const override { return provenance_; }

 private:
  nlohmann::ordered_json provenance_;
  nlohmann::ordered_json cfg_;
  std::vector<LabelEntry> labels_;
  std::vector<cv::Mat> images_;  // the label set's crops, decoded once
  int H_ = 0, W_ = 0;
  geometry::HomographySamplerOptions homography_;
  int margin_ = 3;
  PhotometricOptions photometric_;
  DescriptorLossOptions desc_;
  double lambda_loss_ = 1e-4;
  int64_t batch_ = 1;
  uint64_t seed_ = 0;
  std::unique_ptr<nn::SuperPoint> net_;
  nlohmann::ordered_json validation_;
  std::vector<HomographyPair> val_pairs_;
};

}  // namespace evn::train
