#include "train/homographic_adaptation.h"

#include <cstdio>
#include <filesystem>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "core/file_io.h"
#include "core/npy.h"
#include "core/progress.h"
#include "geometry/image_mat.h"
#include "nn/keypoints.h"
#include "train/config.h"
#include "train/magicpoint.h"
#include "train/synthetic_shapes.h"

namespace evn::train {

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;

geometry::HomographySamplerOptions AdaptationOptions::default_sampler() {
  geometry::HomographySamplerOptions s;  // rpautrat's homographic adaptation parameters
  s.patch_ratio = 0.85;
  s.perspective_amplitude_x = s.perspective_amplitude_y = 0.2;
  s.scaling_amplitude = 0.2;
  s.max_angle = 1.57;
  return s;
}

void AdaptationOptions::check() const {
  if (homographies < 1) fail("adaptation", "homographies = ", homographies, " (expected >= 1)");
  if (border_margin < 0 || nms_radius < 0 || border < 0) fail("adaptation", "margins and radii must be >= 0");
  sampler.check();
}

HeatmapFn superpoint_heatmap(nn::FastSuperPoint& net) {
  return [&net](const cv::Mat& g) {
    Tensor x({1, g.rows, g.cols});
    for (int y = 0; y < g.rows; ++y)
      for (int xx = 0; xx < g.cols; ++xx) x[y * g.cols + xx] = g.at<uint8_t>(y, xx) / 255.f;
    const Tensor prob = nn::score_map(net.run(x).logits);
    return cv::Mat(g.rows, g.cols, CV_32F, const_cast<float*>(prob.data())).clone();
  };
}

cv::Mat adapted_heatmap(const HeatmapFn& detector, const cv::Mat& gray, const AdaptationOptions& o, Rng& rng) {
  o.check();
  if (gray.type() != CV_8UC1 || gray.rows % 8 || gray.cols % 8)
    fail("adaptation", "image must be 8-bit grey with sides multiples of 8, got ", gray.cols, "x", gray.rows);
  const int H = gray.rows, W = gray.cols;
  cv::Mat sum = cv::Mat::zeros(H, W, CV_32F), count = cv::Mat::zeros(H, W, CV_32F);
  const cv::Mat ones(H, W, CV_32F, cv::Scalar(1));
  const cv::Mat erode_k = cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * o.border_margin + 1, 2 * o.border_margin + 1));
  for (int i = 0; i < o.homographies; ++i) {
    const Eigen::Matrix3d Hm = i == 0 ? Eigen::Matrix3d::Identity() : geometry::sample_homography(W, H, o.sampler, rng);
    const cv::Mat h = homography_to_cv(Hm);
    cv::Mat warped, valid;
    cv::warpPerspective(gray, warped, h, gray.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
    cv::warpPerspective(ones, valid, h, gray.size(), cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(0));
    if (o.border_margin > 0) cv::erode(valid, valid, erode_k);
    cv::Mat p = detector(warped);
    if (p.type() != CV_32F || p.size() != gray.size()) fail("adaptation", "the detector must return a CV_32F map of the image's size");
    p = p.mul(valid);
    // Back to the original frame: back(x) = p(Hm x).
    cv::Mat back, vback;
    cv::warpPerspective(p, back, h, gray.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP, cv::BORDER_CONSTANT, cv::Scalar(0));
    cv::warpPerspective(valid, vback, h, gray.size(), cv::INTER_NEAREST | cv::WARP_INVERSE_MAP, cv::BORDER_CONSTANT,
                        cv::Scalar(0));
    sum += back;
    count += vback;
  }
  cv::Mat heat;
  cv::divide(sum, cv::max(count, 1.0), heat);
  return heat;
}

std::vector<Eigen::Vector3f> heatmap_keypoints(const cv::Mat& heat, const AdaptationOptions& o) {
  Tensor s({heat.rows, heat.cols});
  for (int y = 0; y < heat.rows; ++y)
    for (int x = 0; x < heat.cols; ++x) s[y * heat.cols + x] = heat.at<float>(y, x);
  nn::KeypointOptions ko;
  ko.nms_radius = o.nms_radius;
  ko.border = o.border;
  ko.top_k = o.top_k;
  ko.threshold = o.threshold;
  const nn::Keypoints k = nn::detect(s, ko);
  std::vector<Eigen::Vector3f> out;
  for (int64_t i = 0; i < k.scores.numel(); ++i) out.emplace_back(k.keypoints[2 * i], k.keypoints[2 * i + 1], k.scores[i]);
  return out;
}

void CropOptions::check() const {
  if (height < 16 || width < 16 || height % 8 || width % 8)
    fail("crops", "crop size ", width, "x", height, " must be multiples of 8, at least 16");
  if (scales.empty() || crops_per_scale < 1) fail("crops", "need at least one scale and one crop per scale");
  for (double s : scales)
    if (!(s > 0 && s <= 4)) fail("crops", "scale ", s, " outside (0, 4]");
}

std::vector<Crop> photo_crops(const cv::Mat& gray, const CropOptions& o, Rng& rng) {
  o.check();
  std::vector<Crop> out;
  for (double s : o.scales) {
    cv::Mat r;
    const int w = static_cast<int>(std::lround(gray.cols * s)), h = static_cast<int>(std::lround(gray.rows * s));
    if (w < o.width || h < o.height) continue;  // too small at this scale
    cv::resize(gray, r, cv::Size(w, h), 0, 0, s < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    for (int k = 0; k < o.crops_per_scale; ++k) {
      Crop c;
      c.scale = s;
      c.x = static_cast<int>(rng.below(static_cast<uint64_t>(w - o.width + 1)));
      c.y = static_cast<int>(rng.below(static_cast<uint64_t>(h - o.height + 1)));
      c.image = r(cv::Rect(c.x, c.y, o.width, o.height)).clone();
      out.push_back(std::move(c));
    }
  }
  return out;
}

namespace {

json adaptation_json(const LabelSetOptions& o) {
  const auto& a = o.adaptation;
  return {{"homographies", a.homographies}, {"patch_ratio", a.sampler.patch_ratio},
          {"perspective", a.sampler.perspective_amplitude_x}, {"scaling", a.sampler.scaling_amplitude},
          {"max_angle", a.sampler.max_angle}, {"border_margin", a.border_margin}, {"threshold", a.threshold},
          {"nms_radius", a.nms_radius}, {"border", a.border}, {"top_k", a.top_k},
          {"crop_height", o.crops.height}, {"crop_width", o.crops.width}, {"scales", o.crops.scales},
          {"crops_per_scale", o.crops.crops_per_scale}, {"seed", o.seed}};
}

void write_index(const std::string& dir, const json& opts, const std::string& weights, const json& entries) {
  json j;
  j["format"] = "evnexus-homographic-adaptation-v1";
  j["options"] = opts;
  j["weights_recipe_sha1"] = weights;
  j["entries"] = entries;
  const std::string t = j.dump(1) + "\n";
  write_file_atomic(dir + "/index.json", t.data(), t.size());
}

}  // namespace

int64_t build_label_set(nn::SuperPoint& net, Precision prec, const std::vector<PhotoSource>& photos,
                        const LabelSetOptions& o, const std::string& dir, const std::string& weights_sha1) {
  o.adaptation.check();
  o.crops.check();
  if (photos.empty()) fail("adaptation", "no photographs to adapt");
  fs::create_directories(dir);
  const DirLock lock(dir);
  const json opts = adaptation_json(o);
  if (fs::exists(dir + "/index.json")) {  // resuming: the same options and detector, or refuse
    const json old = read_json_file(dir + "/index.json");
    const auto d = config_differences(old.value("options", json()), opts);
    if (!d.empty() || old.value("weights_recipe_sha1", "") != weights_sha1)
      fail("adaptation", dir, " holds labels made with other options or weights (", d.empty() ? "weights" : d[0],
           "): choose another --out or remove it");
  }
  struct Job {
    size_t photo;
    Crop crop;
  };
  std::vector<Job> jobs;
  for (size_t p = 0; p < photos.size(); ++p) {
    Rng rng(sample_seed(o.seed, p));
    for (Crop& c : photo_crops(load_working_gray(photos[p]), o.crops, rng)) jobs.push_back({p, std::move(c)});
  }
  nn::FastSuperPoint fast(net, prec);
  const HeatmapFn heat = superpoint_heatmap(fast);
  Progress bar("homographic adaptation", static_cast<int64_t>(jobs.size()), "crops");
  json entries = json::array();
  bool resuming = true;  // the leading entries done in an earlier session do not count towards the rate
  for (size_t i = 0; i < jobs.size(); ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%05zu", i);
    const std::string png = dir + "/" + name + ".png", npy = dir + "/" + name + ".kp.npy";
    int64_t n = 0;
    if (fs::exists(png) && fs::exists(npy)) {  // done in an earlier session
      n = npy_load(npy).shape.at(0);
    } else {
      if (resuming) bar.resume_from(static_cast<int64_t>(i));
      resuming = false;
      Rng rng(sample_seed(o.seed ^ 0x5851F42D4C957F2DULL, i));
      const std::vector<Eigen::Vector3f> kp =
          heatmap_keypoints(adapted_heatmap(heat, jobs[i].crop.image, o.adaptation, rng), o.adaptation);
      n = static_cast<int64_t>(kp.size());
      Tensor t({n, 3});
      for (int64_t k = 0; k < n; ++k)
        for (int c = 0; c < 3; ++c) t[3 * k + c] = kp[static_cast<size_t>(k)][c];
      npy_save(npy, t);
      geometry::write_png(png, jobs[i].crop.image);  // last: its presence marks the entry complete
    }
    const Job& j = jobs[i];
    entries.push_back({{"file", std::string(name) + ".png"}, {"source", photos[j.photo].id}, {"scale", j.crop.scale},
                       {"x", j.crop.x}, {"y", j.crop.y}, {"keypoints", n}});
    if (o.progress) bar.update(static_cast<int64_t>(i + 1), photos[j.photo].id);
    if ((i + 1) % 25 == 0) write_index(dir, opts, weights_sha1, entries);
  }
  write_index(dir, opts, weights_sha1, entries);
  if (o.progress) bar.finish();
  return static_cast<int64_t>(entries.size());
}

std::vector<LabelEntry> read_label_set(const std::string& dir) {
  const std::string index = dir + "/index.json";
  if (!fs::exists(index)) fail("labels", index, " not found: run `evnexus homographic-adaptation` first");
  const json j = read_json_file(index);
  if (j.value("format", "") != "evnexus-homographic-adaptation-v1")
    fail("labels", index, ": 'format' is not evnexus-homographic-adaptation-v1");
  std::vector<LabelEntry> out;
  for (const json& e : j.at("entries")) {
    LabelEntry le;
    le.image_file = dir + "/" + e.at("file").get<std::string>();
    le.source = e.at("source").get<std::string>();
    std::string npy = le.image_file;
    npy.replace(npy.size() - 4, 4, ".kp.npy");
    const NpyArray a = npy_load(npy);
    if (a.shape.size() != 2 || a.shape[1] != 3) fail("labels", npy, ": expected [N, 3] keypoints");
    for (int64_t k = 0; k < a.shape[0]; ++k)
      le.keypoints.emplace_back(static_cast<float>(a.get_double(3 * k)), static_cast<float>(a.get_double(3 * k + 1)),
                                static_cast<float>(a.get_double(3 * k + 2)));
    if (!fs::exists(le.image_file)) fail("labels", le.image_file, " missing (the label set is incomplete: rerun adaptation)");
    out.push_back(std::move(le));
  }
  if (out.empty()) fail("labels", index, " lists no entries");
  return out;
}

}  // namespace evn::train
