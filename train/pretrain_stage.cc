#include "train/pretrain_stage.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "autograd/ops.h"
#include "core/dist.h"
#include "core/error.h"
#include "train/config.h"
#include "train/pretrain_losses.h"
#include "train/synthetic_shapes.h"

namespace evn::train {

using json = nlohmann::ordered_json;

json pretrain_config_defaults() {
  json j = common_config_defaults("pretrain");
  j["batch"] = 32;
  j["steps"] = 3000;
  j["epochs"] = 0.0;  // > 0: steps = ceil(epochs x pairs / batch), and validation once per epoch
  // METHOD.md A5: AdamW 5e-4, cosine to 1e-7, wd 1e-5, betas (0.9, 0.999), eps 1e-8.
  j["optimizer"]["lr"] = 5e-4;
  j["optimizer"]["min_lr"] = 1e-7;
  j["optimizer"]["weight_decay"] = 1e-5;
  j["optimizer"]["decoupled_weight_decay"] = true;
  j["checkpoint_every"] = 25;
  j["validate_every"] = 250;
  j["teacher"] = "";  // SuperPoint weights; empty: the shipped weights/superpoint_evnexus.safetensors
  j["model"] = {{"bins", 16}, {"latent_adapter", true}};
  j["data"] = {{"roots", json::array()},
               {"window_us", 100000},
               {"crop", 256},
               {"flips", true},
               {"laplacian", {{"enabled", true}, {"threshold", 100.0}}}};
  // objective "kl-hinge" (A5), "einexus-regression" (B 3.1: score MSE and descriptor MAE on event
  // pixels, the ablation) or "kl-regression" (KL and the MAE); kl_weight weights the score term and
  // hinge_weight the descriptor term, whichever they are.
  j["loss"] = {{"objective", "kl-hinge"}, {"latent", true}, {"latent_weight", 1.0}, {"kl_weight", 1.0},
               {"hinge_weight", 1.0},     {"tau", 1.0},     {"margin", 0.2},        {"radius", 1},
               {"max_pixels", 4096}};
  j["validation"] = {{"tasks", ""}, {"limit", 100}, {"top_k", 1024}};
  return j;
}

PretrainObjective pretrain_objective_from_name(const std::string& n) {
  if (n == "kl-hinge") return PretrainObjective::kKlHinge;
  if (n == "einexus-regression") return PretrainObjective::kEiNexusRegression;
  if (n == "kl-regression") return PretrainObjective::kKlRegression;
  fail("config", "'loss.objective' = '", n, "' (expected kl-hinge, einexus-regression or kl-regression)");
}

std::vector<std::string> PretrainStage::loss_names() const {
  return {"loss", "latent", uses_kl(loss_.objective) ? "kl" : "score_mse",
          uses_hinge(loss_.objective) ? "hinge" : "desc_mae", "event_cells"};
}

void PretrainLossOptions::check() const {
  if (max_pixels < 0) fail("config", "'loss.max_pixels' = ", max_pixels, " must be >= 0 (0: every event pixel)");
  for (double w : {latent_weight, kl_weight, hinge_weight})
    if (!(w >= 0)) fail("config", "loss weights must be >= 0, got ", w);
  if (!(tau > 0)) fail("config", "'loss.tau' = ", tau, " must be > 0");
  if (!(margin >= 0)) fail("config", "'loss.margin' = ", margin, " must be >= 0");
  if (radius < 0) fail("config", "'loss.radius' = ", radius, " must be >= 0");
}

namespace {

struct PretrainBatch : Stage::Batch, PretrainTargets {
  double event_cells = 0;        // fraction of cells with events
  double cells = 0, masked = 0;  // cells in the batch (shard), and those with events
};

void put(Tensor& dst, int64_t n, const Tensor& src) {
  const int64_t per = dst.numel() / dst.shape()[0];
  if (src.numel() != per) fail("pretrain", "sample of ", src.numel(), " values for a slot of ", per);
  std::copy(src.data(), src.data() + per, dst.data() + n * per);
}

}  // namespace

PretrainStage::PretrainStage(const json& c, std::unique_ptr<nn::SuperPoint> teacher, json teacher_provenance)
    : teacher_(std::move(teacher)) {
  if (!teacher_) fail("pretrain", "a teacher SuperPoint is required");
  const json& d = c.at("data");
  AlignedPairOptions po;
  po.window_us = d.at("window_us").get<int64_t>();
  po.laplacian_filter = d.at("laplacian").at("enabled").get<bool>();
  po.laplacian_threshold = d.at("laplacian").at("threshold").get<double>();
  std::vector<std::string> roots;
  if (!d.at("roots").is_array()) fail("config", "'data.roots' must be an array of directories");
  for (const auto& r : d.at("roots")) roots.push_back(r.get<std::string>());
  if (roots.empty())
    fail("config", "'data.roots' is empty: name the aligned-pair corpus (scripts/make_pretrain_corpus.sh ROOT writes "
         "ROOT/train), e.g. --set data.roots=[\"/path/to/corpus/train\"]");
  pairs_ = std::make_unique<AlignedPairs>(roots, po);
  crop_ = d.at("crop").get<int>();
  if (crop_ < 16 || crop_ % 8 || crop_ > pairs_->min_width() || crop_ > pairs_->min_height())
    fail("config", "'data.crop' = ", crop_, ": a multiple of 8, >= 16, at most the smallest sequence (",
         pairs_->min_width(), "x", pairs_->min_height(), ")");
  flips_ = d.at("flips").get<bool>();
  const json& m = c.at("model");
  voxel_.bins = m.at("bins").get<int>();
  voxel_.check();
  const json& l = c.at("loss");
  loss_.latent = l.at("latent").get<bool>();
  loss_.latent_weight = l.at("latent_weight").get<double>();
  loss_.kl_weight = l.at("kl_weight").get<double>();
  loss_.hinge_weight = l.at("hinge_weight").get<double>();
  loss_.tau = l.at("tau").get<double>();
  loss_.margin = l.at("margin").get<double>();
  loss_.radius = l.at("radius").get<int>();
  loss_.objective = pretrain_objective_from_name(l.at("objective").get<std::string>());
  loss_.max_pixels = l.at("max_pixels").get<int64_t>();
  loss_.check();
  batch_ = c.at("batch").get<int64_t>();
  if (batch_ < 1) fail("config", "'batch' = ", batch_, " must be >= 1");
  seed_ = c.at("seed").get<uint64_t>();
  const json& v = c.at("validation");
  if (v.at("tasks").get<std::string>().empty())
    fail("config", "'validation.tasks' must name a held-out task list (evnexus simulate's tasks.json; "
         "scripts/make_pretrain_corpus.sh ROOT writes ROOT/val-tumvie/tasks.json)");
  validator_ = std::make_unique<PoseValidator>(v.at("tasks").get<std::string>(), v.at("limit").get<int>(),
                                               v.at("top_k").get<int>(), voxel_);
  teacher_->eval();
  teacher_precision_ = effective_precision(parse_precision(c.at("precision").get<std::string>(), "precision"));
  teacher_fast_ = std::make_unique<nn::FastSuperPoint>(*teacher_, teacher_precision_);
  Rng init(seed_);
  nn::EventBranchOptions eo;
  eo.in_channels = voxel_.bins + 1;
  eo.latent_adapter = m.at("latent_adapter").get<bool>();
  net_ = std::make_unique<nn::EventBranch>(eo, init);
  provenance_["teacher"] = std::move(teacher_provenance);
  provenance_["data"] = pairs_->summary();
  provenance_["data"].erase("per_sequence");
  provenance_["data"]["roots"] = d.at("roots");
  if (dist::is_root())  // one line per job, not per rank
    std::fprintf(stderr, "[pretrain] %zu aligned pairs from %d sequences; the Laplacian-variance filter (%s, %.0f) "
               "dropped %.1f%% of the frames\n", pairs_->size(), pairs_->summary().at("sequences").get<int>(),
               po.laplacian_filter ? "on" : "off", po.laplacian_threshold,
               100 * pairs_->summary().at("laplacian_dropped_fraction").get<double>());
}

int64_t PretrainStage::steps_per_epoch() const {
  return (static_cast<int64_t>(pairs_->size()) + batch_ - 1) / batch_;
}

std::unique_ptr<Stage::Batch> PretrainStage::make_batch(int64_t step) const {
  auto b = std::make_unique<PretrainBatch>();
  const int64_t S = crop_, Sc = crop_ / 8, C = voxel_.bins + 1;
  const int64_t first = shard_.begin(batch_), B = shard_.size(batch_);  // this rank's samples
  b->x = Tensor({B, C, S, S});
  Tensor pixel_mask({B, 1, S, S});
  b->t_feat = Tensor({B, 128, Sc, Sc});
  b->t_logits = Tensor({B, 65, Sc, Sc});
  b->t_desc = Tensor({B, 256, Sc, Sc});
  const uint64_t N = pairs_->size();
  for (int64_t n = 0; n < B; ++n) {
    const uint64_t index = static_cast<uint64_t>(step * batch_ + first + n);
    const AlignedPair p = pairs_->load(epoch_shuffled(seed_ ^ 0x6A09E667F3BCC908ULL, index, N));  // reshuffled each epoch
    Rng rng(sample_seed(seed_ ^ 0xBB67AE8584CAA73BULL, index));
    const PairAugmentation a = sample_pair_augmentation(p.frame.cols, p.frame.rows, crop_, flips_, rng);
    const Tensor x = crop_flip(events::voxel_grid(p.events, voxel_), a, crop_);
    put(b->x, n, x);
    std::copy(x.data() + (C - 1) * S * S, x.data() + C * S * S, pixel_mask.data() + n * S * S);
    const Tensor f = crop_flip(grey_tensor(p.frame).reshape({1, p.frame.rows, p.frame.cols}), a, crop_);
    std::lock_guard<std::mutex> lock(teacher_mutex_);
    const nn::InferenceOutput& o = teacher_fast_->run(f);
    put(b->t_feat, n, o.features);
    put(b->t_logits, n, o.logits);
    put(b->t_desc, n, o.descriptors);
  }
  b->cell_mask = event_cell_mask(pixel_mask);
  b->masked = std::accumulate(b->cell_mask.data(), b->cell_mask.data() + b->cell_mask.numel(), 0.0);
  b->cells = static_cast<double>(b->cell_mask.numel());
  b->event_cells = b->masked / b->cells;
  return b;
}

PretrainLosses pretrain_objective(nn::EventBranch& net, const PretrainTargets& b, const PretrainLossOptions& o) {
  PretrainLosses r;
  r.out = net.forward_all(ag::constant(b.x));
  const nn::EventBranchOutput& out = r.out;
  ag::Var score, desc;
  const double cells = std::accumulate(b.cell_mask.data(), b.cell_mask.data() + b.cell_mask.numel(), 0.0);
  r.latent_count = cells;
  const bool kl = uses_kl(o.objective), hinge = uses_hinge(o.objective);
  Tensor pm;  // B 3.1's terms are on the event pixels: the input's mask channel
  double pixels = 0, sampled = 0;
  if (!kl || !hinge) {
    const int64_t B = b.x.shape()[0], C = b.x.shape()[1], H = b.x.shape()[2], W = b.x.shape()[3];
    pm = Tensor({B, 1, H, W});
    for (int64_t n = 0; n < B; ++n) {
      std::copy(b.x.data() + ((n * C) + C - 1) * H * W, b.x.data() + (n * C + C) * H * W, pm.data() + n * H * W);
      double px = 0;  // the MAE's per-image sample: at most max_pixels of the event pixels
      for (int64_t i = 0; i < H * W; ++i) px += pm[n * H * W + i] > 0 ? 1 : 0;
      pixels += px;
      sampled += o.max_pixels > 0 ? std::min(px, static_cast<double>(o.max_pixels)) : px;
    }
  }
  if (kl) {
    score = score_kl_loss(out.logits, b.t_logits, b.cell_mask, o.tau);
    r.score_count = cells;
  } else {
    score = score_mse_loss(out.logits, b.t_logits, pm);
    r.score_count = pixels;
  }
  if (hinge) {
    const Tensor t_desc = ag::l2_normalize_channels(ag::constant(b.t_desc)).value();
    desc = descriptor_hinge_loss(ag::l2_normalize_channels(out.descriptors), t_desc, b.cell_mask, o.margin, o.radius);
    r.desc_count = cells;
  } else {
    desc = descriptor_mae_loss(out.descriptors, b.t_desc, pm, o.max_pixels);
    r.desc_count = sampled;
  }
  r.score_term = score;
  r.desc_term = desc;
  r.total = ag::add(ag::scale(score, static_cast<float>(o.kl_weight)), ag::scale(desc, static_cast<float>(o.hinge_weight)));
  r.kl = score.value()[0];
  r.hinge = desc.value()[0];
  if (o.latent) {
    const ag::Var lat = latent_l2_loss(out.latent, b.t_feat, b.cell_mask);
    r.latent_term = lat;
    r.latent = lat.value()[0];
    r.total = ag::add(r.total, ag::scale(lat, static_cast<float>(o.latent_weight)));
  }
  return r;
}

std::vector<double> PretrainStage::train_step(const Batch& batch) {
  const auto& b = static_cast<const PretrainBatch&>(batch);
  PretrainLosses l = pretrain_objective(*net_, b, loss_);
  if (shard_.whole()) {
    const std::vector<double> out = {l.total.value()[0], l.latent, l.kl, l.hinge, b.event_cells};
    l.total.backward();
    return out;
  }
  // One rank of R: each term's share of the global batch mean, so the ranks' gradients sum to the
  // one-process gradient; the figures are the global batch's.
  const std::vector<double> share = mean_shares({l.latent_count, l.score_count, l.desc_count});
  ag::Var total = ag::add(ag::scale(l.score_term, static_cast<float>(loss_.kl_weight * share[1])),
                          ag::scale(l.desc_term, static_cast<float>(loss_.hinge_weight * share[2])));
  if (l.latent_term.defined()) total = ag::add(total, ag::scale(l.latent_term, static_cast<float>(loss_.latent_weight * share[0])));
  std::vector<double> fig = {share[0] * l.latent, share[1] * l.kl, share[2] * l.hinge, b.masked, b.cells};
  sum_over_ranks(fig);
  const double lat = loss_.latent ? fig[0] : 0.0;
  const double tot = loss_.kl_weight * fig[1] + loss_.hinge_weight * fig[2] + (loss_.latent ? loss_.latent_weight * lat : 0.0);
  anchored_loss(total, {l.out.logits, l.out.descriptors, l.out.latent}).backward();
  return {tot, lat, fig[1], fig[2], fig[4] > 0 ? fig[3] / fig[4] : 0.0};
}

std::vector<double> PretrainStage::validate() {
  return validator_->run(*net_, *teacher_, teacher_precision_);
}

}  // namespace evn::train
