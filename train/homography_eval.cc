#include "train/homography_eval.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "nn/inference.h"
#include "nn/keypoints.h"
#include "train/synthetic_shapes.h"

namespace evn::train {

using V2 = Eigen::Vector2d;

geometry::HomographySamplerOptions PairSetOptions::default_sampler() {
  geometry::HomographySamplerOptions s;
  s.patch_ratio = 0.85;
  s.perspective_amplitude_x = s.perspective_amplitude_y = 0.2;
  s.scaling_amplitude = 0.2;
  s.max_angle = 0.5;  // HPatches' viewpoint changes stay well below a quarter turn
  return s;
}

PhotometricOptions PairSetOptions::default_photometric() {
  PhotometricOptions p;
  p.brightness = 30;
  p.contrast_min = 0.7;
  p.contrast_max = 1.3;
  p.noise_sigma_max = 3;
  p.motion_blur_max = 0;
  p.shade_max = 0.3;
  return p;
}

void PairSetOptions::check() const {
  if (pairs < 1 || height < 32 || width < 32 || height % 8 || width % 8)
    fail("homography pairs", pairs, " pairs of ", width, "x", height, ": need >= 1 pair, sides multiples of 8 >= 32");
  sampler.check();
  photometric.check();
}

namespace {

bool inside(const V2& p, int W, int H) { return p.x() >= 0 && p.y() >= 0 && p.x() <= W - 1 && p.y() <= H - 1; }

}  // namespace

std::vector<HomographyPair> make_homography_pairs(const std::vector<PhotoSource>& photos, const PairSetOptions& o) {
  o.check();
  if (photos.empty()) fail("homography pairs", "no photographs");
  std::vector<cv::Mat> work;
  for (const PhotoSource& p : photos) work.push_back(load_working_gray(p));
  std::vector<HomographyPair> out;
  for (int i = 0; i < o.pairs; ++i) {
    const size_t k = static_cast<size_t>(i) % photos.size();
    Rng rng(sample_seed(o.seed, static_cast<uint64_t>(i)));
    // Scale the photograph so it is 1.3x the crop (context for B), crop A at a random spot.
    const cv::Mat& g = work[k];
    const double s = std::max(1.3 * o.width / g.cols, 1.3 * o.height / g.rows);
    cv::Mat r;
    cv::resize(g, r, cv::Size(), std::max(s, 1e-3), std::max(s, 1e-3), s < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    const int x0 = static_cast<int>(rng.below(static_cast<uint64_t>(std::max(1, r.cols - o.width + 1)))),
              y0 = static_cast<int>(rng.below(static_cast<uint64_t>(std::max(1, r.rows - o.height + 1))));
    HomographyPair p;
    p.source = photos[k].id;
    p.a = r(cv::Rect(x0, y0, o.width, o.height)).clone();
    p.H = geometry::sample_homography(o.width, o.height, o.sampler, rng);
    // B(x) = r(T^-1 H^-1 x) with T the crop's translation: rendered from the whole rescaled photo.
    Eigen::Matrix3d T = Eigen::Matrix3d::Identity();
    T(0, 2) = -x0;
    T(1, 2) = -y0;
    cv::warpPerspective(r, p.b, homography_to_cv(p.H * T), cv::Size(o.width, o.height), cv::INTER_LINEAR, cv::BORDER_REFLECT);
    photometric_augment(p.b, o.photometric, rng);
    out.push_back(std::move(p));
  }
  return out;
}

PairResult evaluate_pair(const HomographyPair& p, const LocalFeatures& fa, const LocalFeatures& fb, const MatchOptions& o) {
  PairResult r;
  const int W = p.a.cols, Hh = p.a.rows;
  r.keypoints_a = static_cast<int>(fa.keypoints.size());
  r.keypoints_b = static_cast<int>(fb.keypoints.size());
  const Eigen::Matrix3d Hi = geometry::invert_homography(p.H);
  // Repeatability and localisation: keypoints of each image seen in the other.
  const auto wa = geometry::warp_points(p.H, fa.keypoints), wb = geometry::warp_points(Hi, fb.keypoints);
  int vis = 0, rep = 0;
  double loc = 0;
  int loc_n = 0;
  auto nearest = [](const V2& q, const std::vector<V2>& set) {
    double b = std::numeric_limits<double>::infinity();
    for (const V2& s : set) b = std::min(b, (s - q).norm());
    return b;
  };
  for (size_t i = 0; i < wa.size(); ++i)
    if (std::isfinite(wa[i].x()) && inside(wa[i], W, Hh)) {
      ++vis;
      const double d = nearest(wa[i], fb.keypoints);
      if (d <= o.distance) ++rep, loc += d, ++loc_n;
    }
  int vis_a = vis;
  for (size_t i = 0; i < wb.size(); ++i)
    if (std::isfinite(wb[i].x()) && inside(wb[i], W, Hh)) {
      ++vis;
      const double d = nearest(wb[i], fa.keypoints);
      if (d <= o.distance) ++rep, loc += d, ++loc_n;
    }
  r.repeatability = vis ? static_cast<double>(rep) / vis : 0;
  r.localization_error = loc_n ? loc / loc_n : 0;
  r.corner_error = std::numeric_limits<double>::infinity();
  if (fa.keypoints.empty() || fb.keypoints.empty() || fa.descriptors.empty() || fb.descriptors.empty()) return r;
  const int norm = fa.descriptors.type() == CV_8U ? cv::NORM_HAMMING : cv::NORM_L2;
  std::vector<cv::DMatch> m;
  if (o.ratio_test) {
    cv::BFMatcher bf(norm, false);
    std::vector<std::vector<cv::DMatch>> knn;
    bf.knnMatch(fa.descriptors, fb.descriptors, knn, 2);
    for (const auto& k : knn)
      if (k.size() == 2 && k[0].distance < o.ratio * k[1].distance) m.push_back(k[0]);
      else if (k.size() == 1) m.push_back(k[0]);
  } else {
    cv::BFMatcher bf(norm, true);  // cross-check: mutual nearest neighbours
    bf.match(fa.descriptors, fb.descriptors, m);
  }
  r.matches = static_cast<int>(m.size());
  int correct = 0;
  std::vector<cv::Point2f> pa, pb;
  for (const cv::DMatch& d : m) {
    const V2& a = fa.keypoints[static_cast<size_t>(d.queryIdx)];
    const V2& b = fb.keypoints[static_cast<size_t>(d.trainIdx)];
    r.match_pairs.push_back({d.queryIdx, d.trainIdx});
    pa.emplace_back(static_cast<float>(a.x()), static_cast<float>(a.y()));
    pb.emplace_back(static_cast<float>(b.x()), static_cast<float>(b.y()));
    V2 t;
    if (geometry::warp_point(p.H, a, &t) && (t - b).norm() <= o.distance) ++correct;
  }
  const int vis_b = vis - vis_a;
  r.matching_score = vis ? static_cast<double>(correct) / (0.5 * (vis_a + vis_b)) : 0;
  if (m.size() < 4) return r;
  cv::Mat inl;
  // OpenCV's RANSAC seeds its own generator (a fixed seed), so the figures repeat.
  const cv::Mat h = cv::findHomography(pa, pb, cv::RANSAC, o.ransac_px, inl, 2000, 0.995);
  if (h.empty()) return r;
  for (int i = 0; i < inl.rows; ++i) r.inlier_mask.push_back(inl.at<uint8_t>(i) != 0), r.inliers += inl.at<uint8_t>(i) != 0;
  Eigen::Matrix3d He;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) He(i, j) = h.at<double>(i, j);
  const V2 corners[4] = {{0, 0}, {W - 1.0, 0}, {W - 1.0, Hh - 1.0}, {0, Hh - 1.0}};
  double err = 0;
  for (const V2& c : corners) {
    V2 t, e;
    if (!geometry::warp_point(p.H, c, &t) || !geometry::warp_point(He, c, &e)) return r;
    err += (t - e).norm();
  }
  r.corner_error = err / 4;
  return r;
}

HomographyFigures summarize(const std::vector<PairResult>& r) {
  HomographyFigures f;
  f.pairs = static_cast<int>(r.size());
  if (r.empty()) return f;
  for (const PairResult& p : r) {
    f.accuracy_1px += p.corner_error <= 1;
    f.accuracy_3px += p.corner_error <= 3;
    f.accuracy_5px += p.corner_error <= 5;
    f.repeatability += p.repeatability;
    f.localization_error += p.localization_error;
    f.matching_score += p.matching_score;
    f.keypoints += 0.5 * (p.keypoints_a + p.keypoints_b);
    f.matches += p.matches;
  }
  const double n = static_cast<double>(r.size());
  for (double* v : {&f.accuracy_1px, &f.accuracy_3px, &f.accuracy_5px, &f.repeatability, &f.localization_error,
                    &f.matching_score, &f.keypoints, &f.matches})
    *v /= n;
  return f;
}

namespace {

LocalFeatures from_cv(const std::vector<cv::KeyPoint>& kp, const cv::Mat& d) {
  LocalFeatures f;
  for (const cv::KeyPoint& k : kp) f.keypoints.emplace_back(k.pt.x, k.pt.y);
  f.descriptors = d;
  return f;
}

}  // namespace

FeatureExtractor superpoint_extractor(nn::SuperPoint& net, Precision prec, int top_k) {
  auto fast = std::make_shared<nn::FastSuperPoint>(net, prec);  // a snapshot of the weights now
  return [fast, top_k](const cv::Mat& gray) {
    Tensor g({gray.rows, gray.cols});
    for (int y = 0; y < gray.rows; ++y)
      for (int x = 0; x < gray.cols; ++x) g[y * gray.cols + x] = gray.at<uint8_t>(y, x) / 255.f;
    nn::KeypointOptions ko;
    ko.top_k = top_k;
    ko.threshold = 0.f;
    const nn::Features f = nn::extract_superpoint(*fast, g, ko);
    LocalFeatures out;
    const int64_t n = f.kp.keypoints.shape()[0], D = n ? f.kp.descriptors.shape()[1] : 256;
    out.descriptors = cv::Mat(static_cast<int>(n), static_cast<int>(D), CV_32F);
    for (int64_t i = 0; i < n; ++i) {
      out.keypoints.emplace_back(f.kp.keypoints[2 * i], f.kp.keypoints[2 * i + 1]);
      for (int64_t c = 0; c < D; ++c) out.descriptors.at<float>(static_cast<int>(i), static_cast<int>(c)) = f.kp.descriptors[i * D + c];
    }
    return out;
  };
}

FeatureExtractor orb_extractor(int top_k) {
  return [top_k](const cv::Mat& gray) {
    auto orb = cv::ORB::create(top_k);
    std::vector<cv::KeyPoint> kp;
    cv::Mat d;
    orb->detectAndCompute(gray, cv::noArray(), kp, d);
    return from_cv(kp, d);
  };
}

FeatureExtractor sift_extractor(int top_k) {
  return [top_k](const cv::Mat& gray) {
    auto sift = cv::SIFT::create(top_k);
    std::vector<cv::KeyPoint> kp;
    cv::Mat d;
    sift->detectAndCompute(gray, cv::noArray(), kp, d);
    if (static_cast<int>(kp.size()) > top_k) {  // SIFT may return a few more (ties at the cut)
      kp.resize(static_cast<size_t>(top_k));
      d = d.rowRange(0, top_k).clone();
    }
    return from_cv(kp, d);
  };
}

cv::Mat draw_pair_matches(const HomographyPair& p, const LocalFeatures& fa, const LocalFeatures& fb, const PairResult& r) {
  const int W = p.a.cols, H = p.a.rows;
  cv::Mat canvas(H, 2 * W, CV_8UC3), ca, cb;
  cv::cvtColor(p.a, ca, cv::COLOR_GRAY2BGR);
  cv::cvtColor(p.b, cb, cv::COLOR_GRAY2BGR);
  ca.copyTo(canvas(cv::Rect(0, 0, W, H)));
  cb.copyTo(canvas(cv::Rect(W, 0, W, H)));
  for (size_t i = 0; i < r.match_pairs.size(); ++i) {
    const V2& a = fa.keypoints[static_cast<size_t>(r.match_pairs[i].first)];
    const V2& b = fb.keypoints[static_cast<size_t>(r.match_pairs[i].second)];
    const bool in = i < r.inlier_mask.size() && r.inlier_mask[i];
    cv::line(canvas, cv::Point2d(a.x(), a.y()), cv::Point2d(b.x() + W, b.y()), in ? cv::Scalar(0, 200, 0) : cv::Scalar(0, 0, 220),
             1, cv::LINE_AA);
  }
  return canvas;
}

}  // namespace evn::train
