#include "tools/homography_cli.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/error.h"
#include "core/file_io.h"
#include "core/parallel.h"
#include "core/precision.h"
#include "core/progress.h"
#include "geometry/image_mat.h"
#include "tools/model_cli.h"
#include "train/homography_eval.h"

namespace evn::tools {

namespace fs = std::filesystem;

namespace {

struct Args {
  std::string images = "validation", weights, out, precision = "fp32";
  int pairs = 100, height = 480, width = 640, top_k = 1000, plots = 3, threads = 0;
  uint64_t seed = 0;
};

std::string default_weights() {
  try {
    return default_superpoint_weights();
  } catch (const Error&) {
    return "";
  }
}

int run(const Args& a) {
  set_num_threads(a.threads);
  cv::setNumThreads(1);
  if (a.out.empty()) fail("eval-homography", "--out DIR is required");
  fs::create_directories(a.out + "/plots");
  const auto photos = train::photographs_from(a.images, "--images");
  train::PairSetOptions po;
  po.pairs = a.pairs;
  po.height = a.height;
  po.width = a.width;
  po.seed = a.seed;
  const std::vector<train::HomographyPair> pairs = train::make_homography_pairs(photos, po);

  struct Method {
    std::string name;
    train::FeatureExtractor fx;
    train::MatchOptions mo;
  };
  std::vector<Method> methods;
  std::unique_ptr<nn::SuperPoint> net;
  nlohmann::json prov;
  const std::string w = a.weights.empty() ? default_weights() : a.weights;
  if (!w.empty()) {
    net = load_superpoint_weights(w, &prov);
    methods.push_back({"evnexus-superpoint", train::superpoint_extractor(*net, effective_precision(parse_precision(a.precision, "--precision")), a.top_k), {}});
  } else {
    std::fprintf(stderr, "[eval-homography] no SuperPoint weights (--weights, or weights/superpoint_evnexus.safetensors): "
                         "ORB and SIFT only\n");
  }
  methods.push_back({"orb", train::orb_extractor(a.top_k), {}});
  methods.push_back({"sift", train::sift_extractor(a.top_k), {}});
  train::MatchOptions ratio;
  ratio.ratio_test = true;
  methods.push_back({"sift-ratio", train::sift_extractor(a.top_k), ratio});

  std::string csv = "method,pair,source,corner_error,repeatability,localization_error,matching_score,keypoints_a,keypoints_b,matches,inliers\n";
  nlohmann::ordered_json summary;
  summary["protocol"] = {
      {"images", a.images}, {"photographs", photos.size()}, {"pairs", a.pairs}, {"size", {a.width, a.height}},
      {"seed", a.seed}, {"top_k", a.top_k},
      {"homographies", {{"patch_ratio", po.sampler.patch_ratio}, {"perspective", po.sampler.perspective_amplitude_x},
                        {"scaling", po.sampler.scaling_amplitude}, {"max_angle", po.sampler.max_angle}}},
      {"photometric", {{"brightness", po.photometric.brightness}, {"contrast", {po.photometric.contrast_min, po.photometric.contrast_max}},
                       {"noise_sigma_max", po.photometric.noise_sigma_max}, {"shade_max", po.photometric.shade_max}}},
      {"matching", "mutual nearest neighbours (L2 for float, Hamming for ORB); sift-ratio: Lowe's ratio 0.8"},
      {"ransac", "cv::findHomography RANSAC, 3 px, 2000 iterations, confidence 0.995"},
      {"correctness_px", 3.0},
      {"accuracy", "mean corner error of the estimated homography <= 1 / 3 / 5 px"}};
  if (net) summary["weights"] = prov;
  std::printf("%-20s %7s %7s %7s %8s %8s %8s %8s %8s %7s\n", "method", "acc@1", "acc@3", "acc@5", "repeat", "loc_err",
              "m.score", "kp", "matches", "sec");
  for (const Method& m : methods) {
    std::vector<train::PairResult> res;
    Progress bar("eval-homography " + m.name, static_cast<int64_t>(pairs.size()), "pairs");
    const auto t0 = std::chrono::steady_clock::now();
    for (size_t i = 0; i < pairs.size(); ++i) {
      const train::LocalFeatures fa = m.fx(pairs[i].a), fb = m.fx(pairs[i].b);
      res.push_back(train::evaluate_pair(pairs[i], fa, fb, m.mo));
      const train::PairResult& r = res.back();
      char row[512];
      std::snprintf(row, sizeof row, "%s,%zu,%s,%.6g,%.6g,%.6g,%.6g,%d,%d,%d,%d\n", m.name.c_str(), i, pairs[i].source.c_str(),
                    r.corner_error, r.repeatability, r.localization_error, r.matching_score, r.keypoints_a, r.keypoints_b,
                    r.matches, r.inliers);
      csv += row;
      if (static_cast<int>(i) < a.plots) {
        geometry::write_png(a.out + "/plots/" + m.name + "_" + std::to_string(i) + ".png", train::draw_pair_matches(pairs[i], fa, fb, r));
      }
      bar.update(static_cast<int64_t>(i + 1));
    }
    const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const train::HomographyFigures f = train::summarize(res);
    std::printf("%-20s %7.3f %7.3f %7.3f %8.3f %8.3f %8.3f %8.1f %8.1f %7.1f\n", m.name.c_str(), f.accuracy_1px, f.accuracy_3px,
                f.accuracy_5px, f.repeatability, f.localization_error, f.matching_score, f.keypoints, f.matches, sec);
    summary["methods"][m.name] = {{"accuracy_1px", f.accuracy_1px}, {"accuracy_3px", f.accuracy_3px},
                                  {"accuracy_5px", f.accuracy_5px}, {"repeatability", f.repeatability},
                                  {"localization_error_px", f.localization_error}, {"matching_score", f.matching_score},
                                  {"keypoints_per_image", f.keypoints}, {"matches_per_pair", f.matches}, {"seconds", sec}};
  }
  write_file_atomic(a.out + "/results.csv", csv.data(), csv.size());
  const std::string js = summary.dump(2) + "\n";
  write_file_atomic(a.out + "/summary.json", js.data(), js.size());
  std::printf("wrote %s/results.csv, summary.json and plots/\n", a.out.c_str());
  return 0;
}

}  // namespace

void add_eval_homography_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<Args>();
  auto* c = app.add_subcommand("eval-homography",
                               "HPatches-style validation: held-out photographs under random homographies and photometric "
                               "change; our SuperPoint, ORB and SIFT detect (top k), describe, match and fit a homography");
  c->add_option("--images", a->images, "a folder of photographs, or the photo registry's 'validation' (default) / 'training' photographs")
      ->capture_default_str();
  c->add_option("--weights", a->weights, "SuperPoint weights (default: weights/superpoint_evnexus.safetensors; .pth works)");
  c->add_option("--pairs", a->pairs, "image pairs")->capture_default_str();
  c->add_option("--height", a->height, "pair height")->capture_default_str();
  c->add_option("--width", a->width, "pair width")->capture_default_str();
  c->add_option("--top-k", a->top_k, "keypoints per image and method")->capture_default_str();
  c->add_option("--seed", a->seed, "seed of the crops, homographies and photometric changes")->capture_default_str();
  c->add_option("--precision", a->precision, "our network's precision: fp32 or bf16")->capture_default_str();
  c->add_option("--plots", a->plots, "match plots per method")->capture_default_str();
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_option("--out", a->out, "output directory: results.csv, summary.json, plots/")->required();
  c->callback([a, &rc] { rc = run(*a); });
}

}  // namespace evn::tools
