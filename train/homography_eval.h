#pragma once
// HPatches-style homography evaluation on photographs under known random homographies (plus a
// photometric change): detect (top k), describe, match (mutual nearest neighbours; optionally
// Lowe's ratio test), fit a homography by RANSAC. Figures (SuperPoint paper, section 7.2/7.3):
// homography accuracy at 1/3/5 px mean corner error, repeatability and localisation error at
// `distance` px over the shared view, matching score (correct matches / keypoints in the shared view).
// Coordinates: pixels, centres at integers; H maps image A to image B (x_b = H x_a).
#include <Eigen/Core>
#include <functional>
#include <opencv2/core/mat.hpp>
#include <string>
#include <vector>

#include "geometry/homography.h"
#include "train/magicpoint.h"
#include "train/photos.h"

namespace evn::train {

struct HomographyPair {
  std::string source;  // the photograph's id
  cv::Mat a, b;        // CV_8UC1, same size
  Eigen::Matrix3d H;   // x_b = H x_a
};

struct PairSetOptions {
  int pairs = 100, height = 480, width = 640;
  uint64_t seed = 0;
  geometry::HomographySamplerOptions sampler = default_sampler();
  PhotometricOptions photometric = default_photometric();
  void check() const;
  static geometry::HomographySamplerOptions default_sampler();  // patch 0.85, perspective 0.2, scaling 0.2, angle 0.5
  static PhotometricOptions default_photometric();             // brightness 30, contrast 0.7-1.3, noise 3, no blur
};
// `pairs` pairs cycling over the photos; B is rendered from the photograph around A's crop, so
// little of it falls outside the source.
std::vector<HomographyPair> make_homography_pairs(const std::vector<PhotoSource>& photos, const PairSetOptions& o);

struct LocalFeatures {
  std::vector<Eigen::Vector2d> keypoints;
  cv::Mat descriptors;  // one row per keypoint: CV_32F (L2 matching) or CV_8U (binary, Hamming)
};
using FeatureExtractor = std::function<LocalFeatures(const cv::Mat& gray)>;

struct MatchOptions {
  bool ratio_test = false;  // Lowe's ratio test instead of mutual nearest neighbours
  double ratio = 0.8;
  double ransac_px = 3.0;   // RANSAC reprojection threshold
  double distance = 3.0;    // correctness radius for repeatability / matching score
};

struct PairResult {
  double corner_error = 0;  // mean over the 4 corners; +inf when no homography was found
  double repeatability = 0, localization_error = 0, matching_score = 0;
  int keypoints_a = 0, keypoints_b = 0, matches = 0, inliers = 0;
  std::vector<std::pair<int, int>> match_pairs;  // (index in a, index in b)
  std::vector<bool> inlier_mask;
};
PairResult evaluate_pair(const HomographyPair& p, const LocalFeatures& fa, const LocalFeatures& fb, const MatchOptions& o);

struct HomographyFigures {
  double accuracy_1px = 0, accuracy_3px = 0, accuracy_5px = 0;
  double repeatability = 0, localization_error = 0, matching_score = 0;
  double keypoints = 0, matches = 0;  // means per image / per pair
  int pairs = 0;
};
HomographyFigures summarize(const std::vector<PairResult>& r);

// The detectors compared: ours (SuperPoint weights, top k, NMS 4), OpenCV's ORB and SIFT.
FeatureExtractor superpoint_extractor(nn::SuperPoint& net, Precision prec, int top_k);
FeatureExtractor orb_extractor(int top_k);
FeatureExtractor sift_extractor(int top_k);

// A side-by-side picture of a pair's matches: inliers green, outliers red.
cv::Mat draw_pair_matches(const HomographyPair& p, const LocalFeatures& fa, const LocalFeatures& fb, const PairResult& r);

}  // namespace evn::train
