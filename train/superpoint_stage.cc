#include "train/superpoint_stage.h"

#include <algorithm>
#include <numeric>

#include "autograd/ops.h"
#include "core/error.h"
#include "geometry/image_mat.h"
#include "nn/layers.h"
#include "core/safetensors.h"
#include "train/config.h"
#include "train/homography_eval.h"
#include "train/synthetic_shapes.h"

namespace evn::train {

using json = nlohmann::ordered_json;
using V2 = Eigen::Vector2d;

json superpoint_config_defaults() {
  json j = common_config_defaults("superpoint");
  j["steps"] = 3000;
  j["batch"] = 2;
  j["optimizer"]["lr"] = 5e-4;
  j["optimizer"]["warmup_steps"] = 50;
  j["checkpoint_every"] = 50;
  j["validate_every"] = 250;
  j["init"] = "";  // MagicPoint weights to start from; empty: He initialisation
  // rpautrat's superpoint_coco warped pairs and photometric set (METHOD.md A4).
  j["data"] = {{"labels", ""}, {"height", 240}, {"width", 320},
               {"homographic", {{"patch_ratio", 0.75}, {"perspective", 0.1}, {"scaling", 0.25}, {"max_angle", 0.75},
                                {"border_margin", 2}}},
               {"photometric", {{"enabled", true}, {"brightness", 50.0}, {"contrast_min", 0.5}, {"contrast_max", 1.5},
                                {"noise_sigma_max", 10.0}, {"motion_blur_max", 3}, {"shade_max", 0.5}}}};
  j["loss"] = {{"lambda_d", 250.0}, {"positive_margin", 1.0}, {"negative_margin", 0.2}, {"cell_distance", 7.5},
               {"lambda_loss", 1e-4}};
  j["validation"] = {{"pairs", 40}, {"height", 240}, {"width", 320}, {"seed", 77}, {"top_k", 500}};
  return j;
}

std::vector<float> cell_correspondence(const Eigen::Matrix3d& H, int Hc, int Wc, double distance) {
  const int P = Hc * Wc;
  std::vector<float> s(static_cast<size_t>(P) * P, 0.f);
  const double d2 = distance * distance;
  for (int p = 0; p < P; ++p) {
    // Cell centre in pixels (centres at integers): 8 j + 3.5.
    V2 w;
    if (!geometry::warp_point(H, V2(8 * (p % Wc) + 3.5, 8 * (p / Wc) + 3.5), &w)) continue;
    for (int q = 0; q < P; ++q) {
      const double dx = w.x() - (8 * (q % Wc) + 3.5), dy = w.y() - (8 * (q / Wc) + 3.5);
      if (dx * dx + dy * dy <= d2) s[static_cast<size_t>(p) * P + q] = 1.f;
    }
  }
  return s;
}

namespace {

struct PairBatch : Stage::Batch {
  Tensor x1, x2, onehot1, onehot2;  // [B,1,H,W], [B,65,Hc,Wc]
  double cells1 = 0, cells2 = 0;
  std::vector<Tensor> pos_w, neg_w;  // per sample [P, P]: lambda_d s valid2, (1 - s) valid2
  std::vector<double> pairs;         // per sample: valid cells of image 2 x P
};

void fill_image(Tensor& x, int64_t n, const cv::Mat& img) {
  const int H = img.rows, W = img.cols;
  float* d = x.data() + n * H * W;
  for (int y = 0; y < H; ++y)
    for (int xx = 0; xx < W; ++xx) d[y * W + xx] = img.at<uint8_t>(y, xx) / 255.f;
}

double fill_labels(Tensor& onehot, int64_t n, const std::vector<int>& labels, const std::vector<uint8_t>& valid) {
  const int64_t P = static_cast<int64_t>(labels.size());
  double cells = 0;
  for (int64_t c = 0; c < P; ++c)
    if (valid[static_cast<size_t>(c)]) {
      onehot[(n * 65 + labels[static_cast<size_t>(c)]) * P + c] = 1.f;
      cells += 1;
    }
  return cells;
}

}  // namespace

SuperPointStage::SuperPointStage(const json& c) : cfg_(c) {
  const json& d = c.at("data");
  const std::string dir = d.at("labels").get<std::string>();
  if (dir.empty()) fail("config", "'data.labels' must name a homographic-adaptation label set (evnexus homographic-adaptation)");
  labels_ = read_label_set(dir);
  for (const LabelEntry& e : labels_) {
    images_.push_back(geometry::read_image_mat(e.image_file, ImageRead::kGray));
  }
  H_ = d.at("height").get<int>();
  W_ = d.at("width").get<int>();
  if (H_ % 8 || W_ % 8 || H_ < 16 || W_ < 16 || H_ > images_[0].rows || W_ > images_[0].cols)
    fail("config", "'data.height' x 'data.width' = ", H_, "x", W_, ": multiples of 8, at most the label crops' ",
         images_[0].rows, "x", images_[0].cols);
  const json& h = d.at("homographic");
  homography_ = sampler_from_json(h);
  margin_ = h.at("border_margin").get<int>();
  photometric_ = photometric_from_json(d.at("photometric"));
  const json& l = c.at("loss");
  desc_.lambda_d = l.at("lambda_d").get<double>();
  desc_.positive_margin = l.at("positive_margin").get<double>();
  desc_.negative_margin = l.at("negative_margin").get<double>();
  desc_.cell_distance = l.at("cell_distance").get<double>();
  lambda_loss_ = l.at("lambda_loss").get<double>();
  batch_ = c.at("batch").get<int64_t>();
  if (batch_ < 1) fail("config", "'batch' = ", batch_, " must be >= 1");
  seed_ = c.at("seed").get<uint64_t>();
  Rng init(seed_);
  net_ = std::make_unique<nn::SuperPoint>(init);
  nn::he_init(*net_, init);
  const std::string from = c.at("init").get<std::string>();
  if (!from.empty()) {
    net_->load(from);
    const SafeTensors st = SafeTensors::load(from);
    const auto& md = st.metadata();
    provenance_["init"] = {{"file", from}, {"recipe_sha1", md.count("recipe_sha1") ? md.at("recipe_sha1") : ""},
                           {"recipe", md.count("recipe") ? json::parse(md.at("recipe")) : json()}};
  }
  {
    const json index = read_json_file(dir + "/index.json");
    provenance_["labels"] = {{"dir", dir}, {"entries", labels_.size()}, {"options", index.at("options")},
                             {"weights_recipe_sha1", index.at("weights_recipe_sha1")}};
  }
  validation_ = c.at("validation");
}

std::vector<std::string> SuperPointStage::validation_names() const {
  return {"h_acc_3px", "h_acc_1px", "h_acc_5px", "repeatability", "matching_score"};
}

std::unique_ptr<Stage::Batch> SuperPointStage::make_batch(int64_t step) const {
  const int Hc = H_ / 8, Wc = W_ / 8, P = Hc * Wc;
  auto b = std::make_unique<PairBatch>();
  const int64_t first = shard_.begin(batch_), B = shard_.size(batch_);  // this rank's samples
  b->x1 = Tensor({B, 1, H_, W_});
  b->x2 = Tensor({B, 1, H_, W_});
  b->onehot1 = Tensor({B, 65, Hc, Wc});
  b->onehot2 = Tensor({B, 65, Hc, Wc});
  const uint64_t N = labels_.size();
  for (int64_t n = 0; n < B; ++n) {
    const uint64_t index = static_cast<uint64_t>(step * batch_ + first + n);
    const uint64_t e = epoch_shuffled(seed_ ^ 0x2545F4914F6CDD1DULL, index, N);  // a fresh permutation each epoch
    Rng rng(sample_seed(seed_ ^ 0x9FB21C651E98DF25ULL, index));
    const cv::Mat& full = images_[e];
    const int x0 = static_cast<int>(rng.below(static_cast<uint64_t>(full.cols - W_ + 1))),
              y0 = static_cast<int>(rng.below(static_cast<uint64_t>(full.rows - H_ + 1)));
    DetectorSample s1;
    s1.image = full(cv::Rect(x0, y0, W_, H_)).clone();
    for (const Eigen::Vector3f& k : labels_[e].keypoints) {
      const V2 p(k.x() - x0, k.y() - y0);
      if (p.x() >= 0 && p.y() >= 0 && p.x() <= W_ - 1 && p.y() <= H_ - 1) s1.points.push_back(p);
    }
    const Eigen::Matrix3d Hm = geometry::sample_homography(W_, H_, homography_, rng);
    DetectorSample s2 = warp_sample(s1.image, s1.points, Hm, margin_);
    photometric_augment(s1.image, photometric_, rng);
    photometric_augment(s2.image, photometric_, rng);
    std::vector<int> l1, l2;
    std::vector<uint8_t> v1, v2;
    cell_labels(s1, H_, W_, rng, &l1, &v1);
    cell_labels(s2, H_, W_, rng, &l2, &v2);
    fill_image(b->x1, n, s1.image);
    fill_image(b->x2, n, s2.image);
    b->cells1 += fill_labels(b->onehot1, n, l1, v1);
    b->cells2 += fill_labels(b->onehot2, n, l2, v2);
    const std::vector<float> s = cell_correspondence(Hm, Hc, Wc, desc_.cell_distance);
    Tensor pw({P, P}), nw({P, P});
    double valid2 = 0;
    for (int q = 0; q < P; ++q) valid2 += v2[static_cast<size_t>(q)];
    for (int p = 0; p < P; ++p)
      for (int q = 0; q < P; ++q) {
        const float v = v2[static_cast<size_t>(q)], sv = s[static_cast<size_t>(p) * P + q];
        pw[static_cast<int64_t>(p) * P + q] = static_cast<float>(desc_.lambda_d) * sv * v;
        nw[static_cast<int64_t>(p) * P + q] = (1.f - sv) * v;
      }
    b->pos_w.push_back(std::move(pw));
    b->neg_w.push_back(std::move(nw));
    b->pairs.push_back(valid2 * P);
  }
  return b;
}

std::vector<double> SuperPointStage::train_step(const Batch& batch) {
  const auto& b = static_cast<const PairBatch&>(batch);
  const int64_t P = (H_ / 8) * (W_ / 8);
  const nn::SuperPointOutput o1 = net_->forward_all(ag::constant(b.x1));
  const nn::SuperPointOutput o2 = net_->forward_all(ag::constant(b.x2));
  auto ce = [](const ag::Var& logits, const Tensor& onehot, double cells) {
    return ag::scale(ag::masked_sum(ag::log_softmax_channels(logits), onehot), static_cast<float>(-1.0 / std::max(cells, 1.0)));
  };
  // One rank of R: each detector term's share of the global batch mean (its labelled cells); the
  // descriptor term already divides each sample by the global batch size.
  const std::vector<double> share = shard_.whole() ? std::vector<double>{1.0, 1.0} : mean_shares({b.cells1, b.cells2});
  auto shared = [&](const ag::Var& v, double s) { return shard_.whole() ? v : ag::scale(v, static_cast<float>(s)); };
  const ag::Var det = ag::add(shared(ce(o1.logits, b.onehot1, b.cells1), share[0]), shared(ce(o2.logits, b.onehot2, b.cells2), share[1]));
  const ag::Var d1 = ag::l2_normalize_channels(o1.descriptors), d2 = ag::l2_normalize_channels(o2.descriptors);
  ag::Var desc;
  for (int64_t n = 0; n < b.x1.dim(0); ++n) {
    const ag::Var a = ag::reshape(ag::slice(d1, 0, n, n + 1), {256, P});
    const ag::Var c = ag::reshape(ag::slice(d2, 0, n, n + 1), {256, P});
    const ag::Var dot = ag::matmul_tn(a, c);  // [P, P]: cells of image 1 x cells of image 2
    const ag::Var pos = ag::relu(ag::add_scalar(ag::scale(dot, -1.f), static_cast<float>(desc_.positive_margin)));
    const ag::Var neg = ag::relu(ag::add_scalar(dot, static_cast<float>(-desc_.negative_margin)));
    const ag::Var l = ag::scale(ag::add(ag::masked_sum(pos, b.pos_w[static_cast<size_t>(n)]),
                                        ag::masked_sum(neg, b.neg_w[static_cast<size_t>(n)])),
                                static_cast<float>(1.0 / (std::max(b.pairs[static_cast<size_t>(n)], 1.0) * batch_)));
    desc = n == 0 ? l : ag::add(desc, l);
  }
  ag::Var loss = ag::add(det, ag::scale(desc, static_cast<float>(lambda_loss_)));
  if (shard_.whole()) {
    const std::vector<double> out = {loss.value()[0], det.value()[0], desc.value()[0]};
    loss.backward();
    return out;
  }
  std::vector<double> fig = {det.value()[0], desc.value()[0]};
  sum_over_ranks(fig);
  anchored_loss(loss, {o1.logits, o1.descriptors, o2.logits, o2.descriptors}).backward();
  return {fig[0] + lambda_loss_ * fig[1], fig[0], fig[1]};
}

std::vector<double> SuperPointStage::validate() {
  PairSetOptions po;
  po.pairs = validation_.at("pairs").get<int>();
  po.height = validation_.at("height").get<int>();
  po.width = validation_.at("width").get<int>();
  po.seed = validation_.at("seed").get<uint64_t>();
  if (val_pairs_.empty()) {  // the same pairs at every validation: built once
    PhotoFilter f;
    f.split = PhotoSplit::kValidation;
    f.kinds = {PhotoKind::kPhotograph};
    val_pairs_ = make_homography_pairs(available_photos(f), po);
  }
  const std::vector<HomographyPair>& cached = val_pairs_;
  net_->eval();
  const FeatureExtractor ex = superpoint_extractor(*net_, net_->precision(), validation_.at("top_k").get<int>());
  std::vector<PairResult> r;
  for (const HomographyPair& p : cached) r.push_back(evaluate_pair(p, ex(p.a), ex(p.b), MatchOptions()));
  const HomographyFigures f = summarize(r);
  return {f.accuracy_3px, f.accuracy_1px, f.accuracy_5px, f.repeatability, f.matching_score};
}

}  // namespace evn::train
