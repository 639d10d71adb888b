#pragma once
// Homographic adaptation (SuperPoint, METHOD.md A4.2): the detector's heat map averaged over random
// homographies of the image (each warped, run, unwarped, with its validity mask), then NMS and a
// threshold, as pseudo ground-truth keypoints. Also the crops and rescales of photographs it runs
// on, and the on-disk label set the SuperPoint stage trains from.
//
// Label set layout (DIR): index.json {options, weights, entries: [{file, source, scale, x, y,
// keypoints}]}, NNNNN.png (8-bit grey crop), NNNNN.kp.npy (float32 [N, 3]: x, y, score; pixel
// centres at integers). Complete entries are kept on a rerun, so a run resumes where it stopped.
#include <Eigen/Core>
#include <functional>
#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>
#include <string>
#include <vector>

#include "core/rng.h"
#include "geometry/homography.h"
#include "nn/inference.h"
#include "train/photos.h"

namespace evn::train {

struct AdaptationOptions {
  int homographies = 100;  // the identity is always one of them
  geometry::HomographySamplerOptions sampler = default_sampler();
  int border_margin = 3;   // validity mask eroded by this many pixels
  float threshold = 0.015f;
  int nms_radius = 4, border = 4, top_k = 0;  // top_k <= 0: all above the threshold
  void check() const;
  static geometry::HomographySamplerOptions default_sampler();  // patch 0.85, perspective 0.2, scaling 0.2, angle 1.57
};

// Mean heat map [H, W] (CV_32F) of `gray` (CV_8UC1, H and W multiples of 8) over the homographies,
// for any detector mapping an 8-bit image to a same-size CV_32F heat map.
using HeatmapFn = std::function<cv::Mat(const cv::Mat& gray)>;
cv::Mat adapted_heatmap(const HeatmapFn& detector, const cv::Mat& gray, const AdaptationOptions& o, Rng& rng);
// SuperPoint's score map (softmax, dustbin dropped, depth-to-space) as a HeatmapFn.
HeatmapFn superpoint_heatmap(nn::FastSuperPoint& net);
// Keypoints of a heat map: (x, y, score) rows, NMS, border, threshold, top-k, by decreasing score.
std::vector<Eigen::Vector3f> heatmap_keypoints(const cv::Mat& heat, const AdaptationOptions& o);

struct CropOptions {
  int height = 240, width = 320;
  std::vector<double> scales = {1.0, 0.75, 0.5};  // of the working image's size (a crop must fit)
  int crops_per_scale = 4;
  void check() const;
};
// Crops of an image at each scale (area-resized), at seeded random positions.
struct Crop {
  cv::Mat image;
  double scale = 1;
  int x = 0, y = 0;  // top-left in the rescaled image
};
std::vector<Crop> photo_crops(const cv::Mat& gray, const CropOptions& o, Rng& rng);

struct LabelSetOptions {
  AdaptationOptions adaptation;
  CropOptions crops;
  uint64_t seed = 0;
  bool progress = true;
};
// Runs adaptation over every crop of every photo into `dir`; returns the number of entries.
// `weights_recipe_sha1` is recorded so a label set names the detector that made it.
int64_t build_label_set(nn::SuperPoint& net, Precision prec, const std::vector<PhotoSource>& photos,
                        const LabelSetOptions& o, const std::string& dir, const std::string& weights_recipe_sha1);

struct LabelEntry {
  std::string image_file, source;
  std::vector<Eigen::Vector3f> keypoints;
};
// Reads a label set (throws naming the file when incomplete or malformed).
std::vector<LabelEntry> read_label_set(const std::string& dir);

}  // namespace evn::train
