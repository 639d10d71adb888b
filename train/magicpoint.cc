#include "train/magicpoint.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "autograd/ops.h"
#include "core/error.h"
#include "nn/keypoints.h"

namespace evn::train {

using json = nlohmann::ordered_json;
using V2 = Eigen::Vector2d;

json magicpoint_config_defaults() {
  json j = common_config_defaults("magicpoint");
  j["steps"] = 4000;
  j["batch"] = 32;
  j["checkpoint_every"] = 100;
  j["validate_every"] = 250;
  j["optimizer"]["warmup_steps"] = 100;
  j["data"] = {{"height", 120}, {"width", 160}, {"blur_sigma_max", 1.0}, {"noise_sigma_max", 6.0},
               {"homographic", {{"enabled", true}, {"patch_ratio", 0.8}, {"perspective", 0.2}, {"scaling", 0.2},
                                {"max_angle", 1.57}, {"border_margin", 3}}},
               {"photometric", {{"enabled", true}, {"brightness", 50.0}, {"contrast_min", 0.5}, {"contrast_max", 1.5},
                                {"noise_sigma_max", 5.0}, {"motion_blur_max", 5}, {"shade_max", 0.5}}}};
  j["init"] = "he";  // "he" (Kaiming normal) or "pytorch" (the layers' default uniform)
  j["validation"] = {{"samples", 240}, {"seed", 1000003}, {"threshold", 0.015}, {"nms_radius", 4}, {"distance_px", 2.0}};
  return j;
}

void PhotometricOptions::check() const {
  if (brightness < 0 || contrast_min <= 0 || contrast_max < contrast_min || noise_sigma_max < 0 || motion_blur_max < 0 ||
      shade_max < 0 || shade_max > 1)
    fail("photometric", "invalid options: brightness ", brightness, ", contrast [", contrast_min, ", ", contrast_max,
         "], noise ", noise_sigma_max, ", motion blur ", motion_blur_max, ", shade ", shade_max);
}

void photometric_augment(cv::Mat& img, const PhotometricOptions& o, Rng& rng) {
  if (!o.enabled) return;
  cv::Mat f;
  img.convertTo(f, CV_32F);
  const double mean = cv::mean(f)[0];
  const double c = rng.uniform(o.contrast_min, o.contrast_max), b = rng.uniform(-o.brightness, o.brightness);
  f = (f - mean) * c + mean + b;
  if (o.shade_max > 0) {  // a soft shadow: a blurred ellipse darkening part of the image
    cv::Mat m = cv::Mat::zeros(f.size(), CV_32F);
    const cv::Point centre(static_cast<int>(rng.below(static_cast<uint64_t>(f.cols))),
                           static_cast<int>(rng.below(static_cast<uint64_t>(f.rows))));
    const int ax = 1 + static_cast<int>(rng.below(static_cast<uint64_t>(f.cols / 2))),
              ay = 1 + static_cast<int>(rng.below(static_cast<uint64_t>(f.rows / 2)));
    cv::ellipse(m, centre, cv::Size(ax, ay), rng.uniform(0, 180), 0, 360, cv::Scalar(rng.uniform(0, o.shade_max)), cv::FILLED);
    cv::GaussianBlur(m, m, cv::Size(0, 0), 0.15 * std::min(f.cols, f.rows));
    f = f.mul(1 - m);
  }
  const int k = static_cast<int>(rng.below(static_cast<uint64_t>(o.motion_blur_max + 1)));
  if (k > 1) {  // a line kernel at a random angle
    cv::Mat ker = cv::Mat::zeros(k, k, CV_32F);
    const double a = rng.uniform(0, M_PI), r = (k - 1) / 2.0;
    cv::line(ker, cv::Point(static_cast<int>(std::lround(r - r * std::cos(a))), static_cast<int>(std::lround(r - r * std::sin(a)))),
             cv::Point(static_cast<int>(std::lround(r + r * std::cos(a))), static_cast<int>(std::lround(r + r * std::sin(a)))),
             cv::Scalar(1));
    ker /= cv::sum(ker)[0];
    cv::filter2D(f, f, -1, ker, cv::Point(-1, -1), 0, cv::BORDER_REFLECT);
  }
  const double sigma = rng.uniform(0, o.noise_sigma_max);
  for (int y = 0; y < f.rows; ++y) {
    float* row = f.ptr<float>(y);
    uint8_t* out = img.ptr<uint8_t>(y);
    for (int x = 0; x < f.cols; ++x)
      out[x] = static_cast<uint8_t>(std::clamp(std::lround(row[x] + sigma * rng.normal()), 0L, 255L));
  }
}

PhotometricOptions photometric_from_json(const json& p) {
  PhotometricOptions o;
  o.enabled = p.at("enabled").get<bool>();
  o.brightness = p.at("brightness").get<double>();
  o.contrast_min = p.at("contrast_min").get<double>();
  o.contrast_max = p.at("contrast_max").get<double>();
  o.noise_sigma_max = p.at("noise_sigma_max").get<double>();
  o.motion_blur_max = p.at("motion_blur_max").get<int>();
  o.shade_max = p.at("shade_max").get<double>();
  o.check();
  return o;
}

geometry::HomographySamplerOptions sampler_from_json(const json& h) {
  geometry::HomographySamplerOptions o;
  o.patch_ratio = h.at("patch_ratio").get<double>();
  o.perspective_amplitude_x = o.perspective_amplitude_y = h.at("perspective").get<double>();
  o.scaling_amplitude = h.at("scaling").get<double>();
  o.max_angle = h.at("max_angle").get<double>();
  o.check();
  return o;
}

cv::Mat homography_to_cv(const Eigen::Matrix3d& H) {
  cv::Mat h(3, 3, CV_64F);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) h.at<double>(i, j) = H(i, j);
  return h;
}

DetectorSample warp_sample(const cv::Mat& image, const std::vector<V2>& points, const Eigen::Matrix3d& H, int margin) {
  DetectorSample s;
  const cv::Mat h = homography_to_cv(H);
  cv::warpPerspective(image, s.image, h, image.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::Mat ones(image.size(), CV_8UC1, cv::Scalar(1)), valid;
  cv::warpPerspective(ones, valid, h, image.size(), cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(0));
  if (margin > 0) cv::erode(valid, valid, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * margin + 1, 2 * margin + 1)));
  s.valid.assign(valid.datastart, valid.dataend);
  for (const V2& p : geometry::warp_points(H, points)) {
    if (!std::isfinite(p.x()) || !geometry::in_field_of_view(p, image.cols, image.rows)) continue;
    const int x = std::clamp(static_cast<int>(std::lround(p.x())), 0, image.cols - 1),
              y = std::clamp(static_cast<int>(std::lround(p.y())), 0, image.rows - 1);
    if (s.valid[static_cast<size_t>(y) * image.cols + x]) s.points.push_back(p);
  }
  return s;
}

void cell_labels(const DetectorSample& s, int H, int W, Rng& rng, std::vector<int>* labels, std::vector<uint8_t>* cell_valid) {
  const int Hc = H / 8, Wc = W / 8;
  labels->assign(static_cast<size_t>(Hc) * Wc, 64);
  std::vector<int> seen(static_cast<size_t>(Hc) * Wc, 0);
  for (const V2& p : s.points) {
    const int x = std::clamp(static_cast<int>(std::lround(p.x())), 0, W - 1),
              y = std::clamp(static_cast<int>(std::lround(p.y())), 0, H - 1);
    const size_t c = static_cast<size_t>(y / 8) * Wc + x / 8;
    // Reservoir choice: each of the cell's k points ends up kept with probability 1/k.
    if (rng.below(static_cast<uint64_t>(++seen[c])) == 0) (*labels)[c] = 8 * (y % 8) + x % 8;
  }
  cell_valid->assign(static_cast<size_t>(Hc) * Wc, 1);
  if (s.valid.empty()) return;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (!s.valid[static_cast<size_t>(y) * W + x]) (*cell_valid)[static_cast<size_t>(y / 8) * Wc + x / 8] = 0;
}

DetectionFigures detection_figures(const std::vector<std::vector<ScoredPoint>>& det, const std::vector<std::vector<V2>>& truth,
                                   double distance, double threshold) {
  if (det.size() != truth.size()) fail("detection_figures", det.size(), " detection lists for ", truth.size(), " images");
  struct Hit {
    double score;
    bool correct;
  };
  std::vector<Hit> hits;
  DetectionFigures f;
  for (size_t i = 0; i < det.size(); ++i) {
    std::vector<ScoredPoint> d = det[i];
    std::stable_sort(d.begin(), d.end(), [](const ScoredPoint& a, const ScoredPoint& b) { return a.score > b.score; });
    std::vector<bool> used(truth[i].size(), false);
    f.ground_truth += static_cast<int64_t>(truth[i].size());
    for (const ScoredPoint& p : d) {
      int best = -1;
      double bd = distance;
      for (size_t k = 0; k < truth[i].size(); ++k) {
        const double dd = (truth[i][k] - p.p).norm();
        if (!used[k] && dd <= bd) bd = dd, best = static_cast<int>(k);
      }
      if (best >= 0) used[static_cast<size_t>(best)] = true;
      hits.push_back({p.score, best >= 0});
    }
  }
  std::stable_sort(hits.begin(), hits.end(), [](const Hit& a, const Hit& b) { return a.score > b.score; });
  int64_t tp = 0, n = 0, tp_t = 0, n_t = 0;
  double ap = 0;
  for (const Hit& h : hits) {
    ++n;
    if (h.correct) {
      ++tp;
      ap += static_cast<double>(tp) / static_cast<double>(n);  // precision at each recall step
    }
    if (h.score > threshold) ++n_t, tp_t += h.correct;
  }
  f.detections = n_t;
  f.average_precision = f.ground_truth ? ap / static_cast<double>(f.ground_truth) : 0;
  f.precision = n_t ? static_cast<double>(tp_t) / static_cast<double>(n_t) : 0;
  f.recall = f.ground_truth ? static_cast<double>(tp_t) / static_cast<double>(f.ground_truth) : 0;
  return f;
}

namespace {

struct DetectorBatch : Stage::Batch {
  Tensor x, onehot;  // [B,1,H,W] in [0, 1]; [B,65,Hc,Wc] one-hot on valid cells, 0 elsewhere
  double cells = 0;  // valid cells
};

}  // namespace

MagicPointStage::MagicPointStage(const json& c) : cfg_(c) {
  const json& d = c.at("data");
  shapes_.height = d.at("height").get<int>();
  shapes_.width = d.at("width").get<int>();
  shapes_.blur_sigma_max = d.at("blur_sigma_max").get<double>();
  shapes_.noise_sigma_max = d.at("noise_sigma_max").get<double>();
  shapes_.check();
  const json& h = d.at("homographic");
  homographic_ = h.at("enabled").get<bool>();
  homography_ = sampler_from_json(h);
  margin_ = h.at("border_margin").get<int>();
  photometric_ = photometric_from_json(d.at("photometric"));
  batch_ = c.at("batch").get<int64_t>();
  if (batch_ < 1) fail("config", "'batch' = ", batch_, " must be >= 1");
  seed_ = c.at("seed").get<uint64_t>();
  Rng init(seed_);
  net_ = std::make_unique<nn::SuperPoint>(init);
  const std::string how = c.at("init").get<std::string>();
  if (how == "he") nn::he_init(*net_, init);
  else if (how != "pytorch") fail("config", "'init' = '", how, "' (expected he or pytorch)");
  const json& v = c.at("validation");
  val_threshold_ = v.at("threshold").get<double>();
  val_distance_ = v.at("distance_px").get<double>();
  val_nms_ = v.at("nms_radius").get<int>();
  const int64_t nval = v.at("samples").get<int64_t>();
  const uint64_t vseed = v.at("seed").get<uint64_t>();
  if (vseed == seed_) fail("config", "'validation.seed' must differ from 'seed' (", seed_, "): the held-out set is its own stream");
  for (int64_t i = 0; i < nval; ++i) val_.push_back(draw_shapes(shapes_, vseed, static_cast<uint64_t>(i)));
}

std::unique_ptr<Stage::Batch> MagicPointStage::make_batch(int64_t step) const {
  const int H = shapes_.height, W = shapes_.width, Hc = H / 8, Wc = W / 8;
  auto b = std::make_unique<DetectorBatch>();
  b->x = Tensor({batch_, 1, H, W});
  b->onehot = Tensor({batch_, 65, Hc, Wc});
  for (int64_t n = 0; n < batch_; ++n) {
    std::vector<int> labels;
    std::vector<uint8_t> valid;
    const DetectorSample d = training_sample(static_cast<uint64_t>(step * batch_ + n), &labels, &valid);
    float* x = b->x.data() + n * H * W;
    for (int y = 0; y < H; ++y)
      for (int xx = 0; xx < W; ++xx) x[y * W + xx] = d.image.at<uint8_t>(y, xx) / 255.f;
    for (int c = 0; c < Hc * Wc; ++c)
      if (valid[static_cast<size_t>(c)]) {
        b->onehot[(n * 65 + labels[static_cast<size_t>(c)]) * Hc * Wc + c] = 1.f;
        b->cells += 1;
      }
  }
  return b;
}

DetectorSample MagicPointStage::training_sample(uint64_t index, std::vector<int>* labels,
                                               std::vector<uint8_t>* cell_valid) const {
  const int H = shapes_.height, W = shapes_.width;
  const ShapesSample s = draw_shapes(shapes_, seed_, index);
  Rng rng(sample_seed(seed_ ^ 0xA0761D6478BD642FULL, index));  // the augmentation's own stream
  DetectorSample d;
  if (homographic_) {
    d = warp_sample(s.image, s.points, geometry::sample_homography(W, H, homography_, rng), margin_);
  } else {
    d.image = s.image.clone();
    d.points = s.points;
  }
  photometric_augment(d.image, photometric_, rng);
  cell_labels(d, H, W, rng, labels, cell_valid);
  return d;
}

cv::Mat MagicPointStage::training_preview(int count) const {
  const int H = shapes_.height, W = shapes_.width, Wc = W / 8, S = 2, cols = 6;
  const int rows = (count + cols - 1) / cols;
  cv::Mat sheet(rows * H * S, cols * W * S, CV_8UC3, cv::Scalar(0, 0, 0));
  for (int i = 0; i < count; ++i) {
    std::vector<int> labels;
    std::vector<uint8_t> valid;
    const DetectorSample d = training_sample(static_cast<uint64_t>(i), &labels, &valid);
    cv::Mat big, col;
    cv::resize(d.image, big, cv::Size(), S, S, cv::INTER_NEAREST);
    cv::cvtColor(big, col, cv::COLOR_GRAY2BGR);
    for (size_t c = 0; c < labels.size(); ++c) {
      const int cy = static_cast<int>(c) / Wc, cx = static_cast<int>(c) % Wc;
      if (!valid[c]) {
        col(cv::Rect(cx * 8 * S, cy * 8 * S, 8 * S, 8 * S)) *= 0.4;
        continue;
      }
      if (labels[c] == 64) continue;
      const int x = cx * 8 + labels[c] % 8, y = cy * 8 + labels[c] / 8;
      cv::circle(col, cv::Point(x * S + S / 2, y * S + S / 2), 2, cv::Scalar(0, 0, 255), cv::FILLED);
    }
    col.copyTo(sheet(cv::Rect((i % cols) * W * S, (i / cols) * H * S, W * S, H * S)));
  }
  return sheet;
}

std::vector<double> MagicPointStage::train_step(const Batch& batch) {
  const auto& b = static_cast<const DetectorBatch&>(batch);
  const ag::Var logits = net_->forward_detector(ag::constant(b.x));
  ag::Var loss = ag::scale(ag::masked_sum(ag::log_softmax_channels(logits), b.onehot),
                                 static_cast<float>(-1.0 / std::max(b.cells, 1.0)));
  const double v = loss.value()[0];
  loss.backward();
  return {v};
}

std::vector<double> MagicPointStage::validate() {
  nn::KeypointOptions ko;
  ko.nms_radius = val_nms_;
  ko.border = 4;
  ko.top_k = 0;
  ko.threshold = 1e-3f;  // low, so the average precision sees the whole ranking
  std::vector<std::vector<ScoredPoint>> det;
  std::vector<std::vector<V2>> truth;
  for (const ShapesSample& s : val_) {
    Tensor g({s.image.rows, s.image.cols});
    for (int y = 0; y < s.image.rows; ++y)
      for (int x = 0; x < s.image.cols; ++x) g[y * s.image.cols + x] = s.image.at<uint8_t>(y, x) / 255.f;
    const nn::Features f = nn::extract_superpoint(*net_, g, ko);
    std::vector<ScoredPoint> d;
    for (int64_t i = 0; i < f.kp.keypoints.shape()[0]; ++i)
      d.push_back({V2(f.kp.keypoints[2 * i], f.kp.keypoints[2 * i + 1]), f.kp.scores[i]});
    det.push_back(std::move(d));
    std::vector<V2> t;  // the same border rule as the detections
    for (const V2& p : s.points)
      if (p.x() >= ko.border && p.y() >= ko.border && p.x() < s.image.cols - ko.border && p.y() < s.image.rows - ko.border)
        t.push_back(p);
    truth.push_back(std::move(t));
  }
  const DetectionFigures f = detection_figures(det, truth, val_distance_, val_threshold_);
  return {f.average_precision, f.precision, f.recall};
}

}  // namespace evn::train
