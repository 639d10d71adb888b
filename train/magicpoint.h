#pragma once
// MagicPoint (SuperPoint's detector pretraining, METHOD.md A4.1): the SuperPoint encoder + detector
// head on synthetic shapes, 65-way cross-entropy per 8x8 cell (dustbin when the cell holds no
// corner, one of them at random when it holds several), random homographic and photometric
// augmentation, loss over the cells the warp leaves fully valid. Validation: precision, recall and
// mAP of the detections on a fixed held-out synthetic set.
#include <Eigen/Core>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>
#include <vector>

#include "geometry/homography.h"
#include "nn/superpoint.h"
#include "train/synthetic_shapes.h"
#include "train/trainer.h"

namespace evn::train {

nlohmann::ordered_json magicpoint_config_defaults();

// Photometric augmentation of an 8-bit image (SuperPoint's set, scaled to our use).
struct PhotometricOptions {
  bool enabled = true;
  double brightness = 50;                 // additive, uniform in [-this, this] grey levels
  double contrast_min = 0.5, contrast_max = 1.5;  // multiplicative about the mean
  double noise_sigma_max = 5;             // Gaussian noise sigma from [0, this]
  int motion_blur_max = 5;                // kernel length from [0, this] px (0, 1: none)
  double shade_max = 0.5;                 // darkening of a random soft ellipse, up to this fraction
  void check() const;
};
void photometric_augment(cv::Mat& img, const PhotometricOptions& o, Rng& rng);
// The config blocks both teacher stages share: "photometric" and "homographic" (its
// patch_ratio, perspective, scaling, max_angle; the stages read their other keys themselves).
PhotometricOptions photometric_from_json(const nlohmann::ordered_json& j);
geometry::HomographySamplerOptions sampler_from_json(const nlohmann::ordered_json& j);
// An Eigen homography as OpenCV's 3x3 CV_64F matrix (for warpPerspective).
cv::Mat homography_to_cv(const Eigen::Matrix3d& H);

// A training sample: image and keypoints after augmentation, and its cell labels.
struct DetectorSample {
  cv::Mat image;                        // CV_8UC1
  std::vector<Eigen::Vector2d> points;  // in the image, (x, y)
  std::vector<uint8_t> valid;           // per pixel: 1 where the warp has source content (eroded)
};
// Warps image, points and validity by H (x_warped = H x), border margin `margin` pixels.
DetectorSample warp_sample(const cv::Mat& image, const std::vector<Eigen::Vector2d>& points, const Eigen::Matrix3d& H,
                           int margin);
// Cell labels [Hc * Wc] in 0..64 (64 = dustbin; pixel (x, y) in cell (y/8, x/8) has label
// 8 (y%8) + x%8) and per-cell validity (every pixel of the cell valid).
void cell_labels(const DetectorSample& s, int H, int W, Rng& rng, std::vector<int>* labels, std::vector<uint8_t>* cell_valid);

// Precision / recall at a score threshold and average precision over all detections: a detection
// is correct when it lies within `distance` px of a ground-truth point not matched before (greedy
// by decreasing score).
struct DetectionFigures {
  double precision = 0, recall = 0, average_precision = 0;
  int64_t detections = 0, ground_truth = 0;
};
struct ScoredPoint {
  Eigen::Vector2d p;
  double score;
};
DetectionFigures detection_figures(const std::vector<std::vector<ScoredPoint>>& detections,
                                   const std::vector<std::vector<Eigen::Vector2d>>& truth, double distance,
                                   double threshold);

class MagicPointStage : public Stage {
 public:
  explicit MagicPointStage(const nlohmann::ordered_json& config);
  std::string architecture() const override { return "superpoint"; }
  nn::Module& model() override { return *net_; }
  nn::SuperPoint& net() { return *net_; }
  std::vector<std::string> loss_names() const override { return {"loss"}; }
  std::vector<std::string> validation_names() const override { return {"map", "precision", "recall"}; }
  int64_t samples_per_step() const override { return batch_; }
  std::unique_ptr<Batch> make_batch(int64_t step) const override;
  std::vector<double> train_step(const Batch& b) override;
  std::vector<double> validate() override;
  // Training sample `index` of the stream after augmentation, with its cell labels: what make_batch
  // feeds the network (and --preview draws).
  DetectorSample training_sample(uint64_t index, std::vector<int>* labels, std::vector<uint8_t>* cell_valid) const;
  // A sheet of augmented training samples with their cell labels (red) and invalid cells (dimmed).
  cv::Mat training_preview(int count) const;

 private:
  nlohmann::ordered_json cfg_;
  ShapesOptions shapes_;
  geometry::HomographySamplerOptions homography_;
  bool homographic_ = true;
  int margin_ = 3;
  PhotometricOptions photometric_;
  int64_t batch_ = 1;
  uint64_t seed_ = 0;
  std::unique_ptr<nn::SuperPoint> net_;
  std::vector<ShapesSample> val_;
  double val_threshold_ = 0.015, val_distance_ = 2;
  int val_nms_ = 4;
};

}  // namespace evn::train
