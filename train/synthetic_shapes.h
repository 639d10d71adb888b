#pragma once
// Synthetic shapes for MagicPoint (SuperPoint's stage 1, METHOD.md A4): lines, polygons, multiple
// polygons, ellipses, stars, checkerboards, stripes and cubes drawn on textured random
// backgrounds, with blur and noise; the labels are the exact junction and corner points.
// Drawn at 2x and area-downscaled, so edges are anti-aliased. Deterministic in (seed, index).
// Points: (x, y) in pixels of the output image, pixel centres at integers.
#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "core/rng.h"

namespace evn::train {

enum class ShapeKind { kLines, kPolygon, kMultiplePolygons, kEllipses, kStar, kCheckerboard, kStripes, kCube, kNoise };
constexpr int kShapeKinds = 9;
const char* shape_kind_name(ShapeKind k);

struct ShapesOptions {
  int height = 120, width = 160;
  double blur_sigma_max = 1.0;      // final Gaussian blur sigma drawn from [0, this] px
  double noise_sigma_max = 6.0;     // Gaussian read noise sigma drawn from [0, this] grey levels
  std::vector<ShapeKind> kinds;     // empty: all nine, equally often
  void check() const;
};

struct ShapesSample {
  cv::Mat image;                          // CV_8UC1, height x width
  std::vector<Eigen::Vector2d> points;    // junctions and corners
  ShapeKind kind = ShapeKind::kLines;
};

// Sample `index` of the stream `seed`: the same pair always gives the same bytes.
ShapesSample draw_shapes(const ShapesOptions& o, uint64_t seed, uint64_t index);
ShapesSample draw_shapes(const ShapesOptions& o, ShapeKind kind, Rng& rng);

// A sheet of samples with their labels drawn (red dots), for looking at: one row per kind.
cv::Mat shapes_preview(const ShapesOptions& o, uint64_t seed, int per_kind);

// Per-sample stream seeds: distinct, well-mixed seeds from (stream seed, index).
uint64_t sample_seed(uint64_t seed, uint64_t index);
// Sample `index` of an epoch-wise shuffled stream over n items: item perm_e[index % n] of epoch
// e = index / n, perm_e a Fisher-Yates permutation drawn from (seed, e) alone.
uint64_t epoch_shuffled(uint64_t seed, uint64_t index, uint64_t n);

}  // namespace evn::train
