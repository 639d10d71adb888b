#include "train/distill.h"

#include "core/parallel.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "autograd/ops.h"
#include "core/dist.h"
#include "core/error.h"
#include "events/warp.h"
#include "geometry/fundamental.h"
#include "geometry/matching.h"
#include "train/synthetic_shapes.h"

namespace evn::train {

using json = nlohmann::ordered_json;

json distill_config_defaults() {
  json j = common_config_defaults("distill");
  j["batch"] = 8;
  j["steps"] = 2000;
  j["epochs"] = 0.0;  // > 0: steps = ceil(epochs x slices / batch)
  // METHOD.md A6: AdamW 1e-4, cosine to 1e-6, wd 1e-4, grad-norm clip 1.0, batch 8.
  j["optimizer"]["lr"] = 1e-4;
  j["optimizer"]["min_lr"] = 1e-6;
  j["optimizer"]["weight_decay"] = 1e-4;
  j["optimizer"]["decoupled_weight_decay"] = true;
  j["clip_grad_norm"] = 1.0;
  j["checkpoint_every"] = 25;
  j["validate_every"] = 250;
  j["log_every"] = 5;
  j["init"] = "";     // the pretrained event branch; empty: the shipped weights/event_pretrained.safetensors
  j["teacher"] = "";  // SuperPoint weights; empty: the shipped weights/superpoint_evnexus.safetensors
  // A6: momentum 0.9999 TUM-VIE-like (0.999 MVSEC-like); the teacher keeps the initial weights
  // for the first start_step steps.
  j["ema"] = {{"momentum", 0.9999}, {"start_step", 1000}};
  j["model"] = {{"bins", 16}};
  // crop [height, width] of the event sensor, multiples of 8; frame_gap: frames between the
  // slice's frame and the frame shown. A6's sampler for the student's homography.
  j["data"] = {{"roots", json::array()},
               {"window_us", 20000},
               {"crop", {264, 352}},
               {"frame_gap", {1, 4}},
               {"homography",
                {{"patch_ratio", 0.8}, {"perspective", 0.2}, {"scaling", 0.1}, {"max_angle", 1.0}}}};
  j["labels"] = {{"th_i", 1.5},           {"th_e", 5.0},
                 {"confidence", "epipolar"}, {"ransac_threshold", 1.0},
                 {"ransac_confidence", 0.999}, {"top_k", 1024},
                 {"nms_radius", 4}};
  j["loss"] = {{"margin", 0.2}};
  j["validation"] = {{"tasks", ""}, {"limit", 100}, {"top_k", 1024}};
  j["validate_initial"] = true;  // the pretrained branch competes for best.safetensors: adapting must beat it
  return j;
}

DistillConfidence distill_confidence_from_name(const std::string& n) {
  if (n == "epipolar") return DistillConfidence::kEpipolar;
  if (n == "none") return DistillConfidence::kNone;
  if (n == "descriptor") return DistillConfidence::kDescriptor;
  fail("config", "'labels.confidence' = '", n, "' (expected epipolar, none or descriptor)");
}

void DistillLabelOptions::check() const {
  if (!(th_i >= 0) || !(th_e >= 0)) fail("config", "'labels.th_i' = ", th_i, ", 'labels.th_e' = ", th_e, ": must be >= 0 pixels");
  if (!(ransac_threshold > 0) || !(ransac_confidence > 0 && ransac_confidence < 1))
    fail("config", "'labels.ransac_threshold' = ", ransac_threshold, " must be > 0 and 'labels.ransac_confidence' = ",
         ransac_confidence, " in (0, 1)");
}

namespace {

Eigen::Vector2d point(const Tensor& kp, int64_t i) { return {kp[2 * i], kp[2 * i + 1]}; }

}  // namespace

PseudoLabels pseudo_labels(const nn::Features& te, const nn::Features& se, const nn::Features& image,
                           const Eigen::Matrix3d& H, const Tensor& mask, const DistillLabelOptions& o, uint64_t seed) {
  o.check();
  check_ndim("pseudo_labels", "student_mask", mask, 2);
  PseudoLabels r;
  auto count = [](const nn::Features& f) { return f.kp.keypoints.defined() ? f.kp.keypoints.dim(0) : int64_t{0}; };
  if (count(te) == 0 || count(image) == 0) return r;
  const geometry::Matches mt = geometry::match_mnn(te.kp.descriptors, image.kp.descriptors);
  r.teacher_matches = static_cast<int64_t>(mt.size());
  geometry::Matches ms;
  if (count(se) > 0) ms = geometry::match_mnn(se.kp.descriptors, image.kp.descriptors);
  r.student_matches = static_cast<int64_t>(ms.size());
  geometry::Points2 pe, pi;
  for (size_t k = 0; k < mt.size(); ++k) {
    pe.push_back(point(te.kp.keypoints, mt.idx0[k]));
    pi.push_back(point(image.kp.keypoints, mt.idx1[k]));
  }
  Eigen::Matrix3d F = Eigen::Matrix3d::Zero();
  if (o.confidence == DistillConfidence::kEpipolar && pe.size() >= 8) {  // on all teacher matches
    geometry::FundamentalOptions fo;
    fo.ransac.threshold = o.ransac_threshold;
    fo.ransac.confidence = o.ransac_confidence;
    fo.seed = seed;
    const geometry::FundamentalResult f = geometry::estimate_fundamental(pe, pi, fo);
    r.f_success = f.success;
    r.f_inliers = f.stats.num_inliers;
    F = f.F;
  }
  const int64_t h = mask.dim(0), w = mask.dim(1);
  for (size_t k = 0; k < mt.size(); ++k) {
    // th_i: the student's matched image keypoint nearest to the teacher's.
    double best = std::numeric_limits<double>::infinity();
    size_t q_best = 0;
    for (size_t q = 0; q < ms.size(); ++q) {
      const double d = (point(image.kp.keypoints, ms.idx1[q]) - pi[k]).norm();
      if (d < best) best = d, q_best = q;
    }
    if (!(best <= o.th_i)) continue;
    ++r.kept_image;
    // th_e: H e_t against the student's event keypoint matched to that image keypoint.
    Eigen::Vector2d p;
    if (!geometry::warp_point(H, pe[k], &p)) continue;
    if (!((p - point(se.kp.keypoints, ms.idx0[q_best])).norm() <= o.th_e)) continue;
    ++r.kept_event;
    const int64_t px = std::llround(p.x()), py = std::llround(p.y());
    if (px < 0 || py < 0 || px >= w || py >= h || mask[py * w + px] <= 0) continue;
    ++r.kept_mask;
    double c = 1;
    if (o.confidence == DistillConfidence::kEpipolar) {
      if (!r.f_success) continue;  // no epipolar prior this sample: no confidence, no label
      c = std::exp(-geometry::sampson_distance(F, pe[k], pi[k]));
    } else if (o.confidence == DistillConfidence::kDescriptor) {
      c = std::max(0.0, static_cast<double>(mt.similarity[k]));  // the teacher's own match similarity
    }
    r.points.push_back(p);
    r.image_index.push_back(mt.idx1[k]);
    r.confidence.push_back(c);
  }
  return r;
}

template <class T>
DistillLossT<T> distill_loss(const ag::VarT<T>& logits, const ag::VarT<T>& raw_desc, const std::vector<PseudoLabels>& labels,
                             const std::vector<const nn::Features*>& image, double margin) {
  using V = ag::VarT<T>;
  using Tn = TensorT<T>;
  check_ndim("distill_loss", "logits", logits.value(), 4);
  check_ndim("distill_loss", "raw_desc", raw_desc.value(), 4);
  const int64_t B = logits.shape()[0], h = logits.shape()[2], w = logits.shape()[3], D = raw_desc.shape()[1];
  if (logits.shape()[1] != 65 || raw_desc.shape()[0] != B || raw_desc.shape()[2] != h || raw_desc.shape()[3] != w)
    fail("distill_loss", "logits ", shape_str(logits.shape()), " and descriptors ", shape_str(raw_desc.shape()),
         ": expected [B, 65, h, w] and [B, D, h, w]");
  if (static_cast<int64_t>(labels.size()) != B || static_cast<int64_t>(image.size()) != B)
    fail("distill_loss", labels.size(), " label sets and ", image.size(), " image feature sets for a batch of ", B);
  DistillLossT<T> r;
  for (const PseudoLabels& l : labels) r.labels += static_cast<int64_t>(l.points.size());
  if (r.labels == 0) {
    r.total = ag::constant(Tn({1}));
    return r;
  }
  const V prob = ag::softmax_channels(logits);
  const V score = ag::depth_to_space(ag::slice(prob, 1, 0, 64), 8);  // [B, 1, 8h, 8w]
  const V desc = ag::l2_normalize_channels(raw_desc);
  V total;
  double score_sum = 0, desc_sum = 0;
  for (int64_t n = 0; n < B; ++n) {
    const PseudoLabels& l = labels[static_cast<size_t>(n)];
    const int64_t P = static_cast<int64_t>(l.points.size());
    if (P == 0) continue;
    const nn::Features& im = *image[static_cast<size_t>(n)];
    const int64_t Ni = im.kp.descriptors.dim(0);
    if (im.kp.descriptors.dim(1) != D)
      fail("distill_loss", "image descriptors of ", im.kp.descriptors.dim(1), " dims for student descriptors of ", D);
    Tn ps({P, 2}), pd({P, 2}), target({P, 1}), conf({P, 1});
    for (int64_t i = 0; i < P; ++i) {
      const Eigen::Vector2d& p = l.points[static_cast<size_t>(i)];
      ps[2 * i] = static_cast<T>(p.x());
      ps[2 * i + 1] = static_cast<T>(p.y());
      // The descriptor map at 1/8 in LightGlue's convention (nn/keypoints.h sample_descriptors).
      pd[2 * i] = static_cast<T>((p.x() - 3.5) * (w - 1) / (8.0 * w - 4.5));
      pd[2 * i + 1] = static_cast<T>((p.y() - 3.5) * (h - 1) / (8.0 * h - 4.5));
      target[i] = static_cast<T>(im.kp.scores[l.image_index[static_cast<size_t>(i)]]);
      conf[i] = static_cast<T>(l.confidence[static_cast<size_t>(i)]);
    }
    const V sn = ag::reshape(ag::slice(score, 0, n, n + 1), {1, 8 * h, 8 * w});
    const V s_term = ag::abs(ag::sub(ag::bilinear_sample(sn, ps), ag::constant(target)));  // [P, 1]
    const V dm = ag::reshape(ag::slice(desc, 0, n, n + 1), {D, h, w});
    const V dv = ag::reshape(ag::l2_normalize_channels(ag::reshape(ag::bilinear_sample(dm, pd), {P, D, 1, 1})), {P, D});
    // Positives d_I,i and hard negatives: the image descriptor most similar to d_s(p) other than i.
    Tn pos({P, D}), neg({P, D});
    const Tn& v = dv.value();
    for (int64_t i = 0; i < P; ++i) {
      const int32_t ii = l.image_index[static_cast<size_t>(i)];
      for (int64_t d = 0; d < D; ++d) pos[i * D + d] = static_cast<T>(im.kp.descriptors[ii * D + d]);
      double best = -std::numeric_limits<double>::infinity();
      int64_t jb = -1;
      for (int64_t j = 0; j < Ni; ++j) {
        if (j == ii) continue;
        double s = 0;
        for (int64_t d = 0; d < D; ++d) s += static_cast<double>(v[i * D + d]) * im.kp.descriptors[j * D + d];
        if (s > best) best = s, jb = j;
      }
      if (jb >= 0)  // else zero: no hinge
        for (int64_t d = 0; d < D; ++d) neg[i * D + d] = static_cast<T>(im.kp.descriptors[jb * D + d]);
    }
    const V s_pos = ag::sum_dim(ag::mul(dv, ag::constant(pos)), 1);  // [P, 1]
    const V s_neg = ag::sum_dim(ag::mul(dv, ag::constant(neg)), 1);
    const V d_term = ag::add(ag::add_scalar(ag::scale(s_pos, T(-1)), T(1)),
                                   ag::relu(ag::add_scalar(s_neg, static_cast<T>(-margin))));
    const V c = ag::constant(conf);
    for (int64_t i = 0; i < P; ++i) {
      score_sum += static_cast<double>(conf[i]) * s_term.value()[i];
      desc_sum += static_cast<double>(conf[i]) * d_term.value()[i];
    }
    const V ln = ag::sum(ag::mul(ag::add(s_term, d_term), c));
    total = total.defined() ? ag::add(total, ln) : ln;
  }
  const double N = static_cast<double>(r.labels);
  r.total = ag::scale(total, static_cast<T>(1.0 / N));
  r.score = score_sum / N;
  r.desc = desc_sum / N;
  return r;
}

template DistillLossT<float> distill_loss<float>(const ag::VarT<float>&, const ag::VarT<float>&,
                                                 const std::vector<PseudoLabels>&, const std::vector<const nn::Features*>&, double);
template DistillLossT<double> distill_loss<double>(const ag::VarT<double>&, const ag::VarT<double>&,
                                                   const std::vector<PseudoLabels>&, const std::vector<const nn::Features*>&,
                                                   double);

namespace {

struct DistillBatch : Stage::Batch {
  Tensor xt, xs;  // [B, C, h, w]: the teacher's crop and the student's warped crop
  std::vector<Eigen::Matrix3d> H;
  std::vector<std::shared_ptr<const nn::Features>> image;
  std::vector<uint64_t> ransac_seed;
  double events = 0, kept_events = 0;  // per sample, before and after the warp
};

void put(Tensor& dst, int64_t n, const Tensor& src) {
  const int64_t per = dst.numel() / dst.shape()[0];
  if (src.numel() != per) fail("distill", "sample of ", src.numel(), " values for a slot of ", per);
  std::copy(src.data(), src.data() + per, dst.data() + n * per);
}

Tensor slot(const Tensor& x, int64_t n) {  // [C, h, w] view of batch entry n
  const Shape& s = x.shape();
  return x.slice_batch(n, n + 1).reshape({s[1], s[2], s[3]});
}

}  // namespace

DistillStage::DistillStage(const json& c, std::unique_ptr<nn::EventBranch> init, std::unique_ptr<nn::SuperPoint> image_teacher,
                           json provenance)
    : provenance_(std::move(provenance)), image_teacher_(std::move(image_teacher)), student_(std::move(init)) {
  if (!student_) fail("distill", "an initial (pretrained) event branch is required");
  if (!image_teacher_) fail("distill", "a SuperPoint image teacher is required");
  const json& d = c.at("data");
  TargetDataOptions to;
  to.window_us = d.at("window_us").get<int64_t>();
  const json& gap = d.at("frame_gap");
  if (!gap.is_array() || gap.size() != 2) fail("config", "'data.frame_gap' = ", gap.dump(), ": expected [min, max]");
  to.min_gap = gap[0].get<int>();
  to.max_gap = gap[1].get<int>();
  std::vector<std::string> roots;
  if (!d.at("roots").is_array()) fail("config", "'data.roots' must be an array of directories");
  for (const auto& r : d.at("roots")) roots.push_back(r.get<std::string>());
  if (roots.empty())
    fail("config", "'data.roots' is empty: name the target recordings (--data DIR, TUM-VIE or MVSEC layout)");
  data_ = std::make_unique<TargetSequences>(roots, to);
  const json& cr = d.at("crop");
  if (!cr.is_array() || cr.size() != 2) fail("config", "'data.crop' = ", cr.dump(), ": expected [height, width]");
  crop_h_ = cr[0].get<int>();
  crop_w_ = cr[1].get<int>();
  if (crop_h_ < 16 || crop_w_ < 16 || crop_h_ % 8 || crop_w_ % 8 || crop_w_ > data_->min_event_width() ||
      crop_h_ > data_->min_event_height())
    fail("config", "'data.crop' = [", crop_h_, ", ", crop_w_, "]: multiples of 8, >= 16, at most the smallest event sensor (",
         data_->min_event_height(), " high, ", data_->min_event_width(), " wide)");
  const json& hs = d.at("homography");
  homography_.patch_ratio = hs.at("patch_ratio").get<double>();
  homography_.perspective_amplitude_x = homography_.perspective_amplitude_y = hs.at("perspective").get<double>();
  homography_.scaling_amplitude = hs.at("scaling").get<double>();
  homography_.max_angle = hs.at("max_angle").get<double>();
  homography_.check();
  voxel_.bins = c.at("model").at("bins").get<int>();
  voxel_.check();
  if (student_->options().in_channels != voxel_.bins + 1)
    fail("distill", "the initial event branch takes ", student_->options().in_channels, " channels, 'model.bins' = ",
         voxel_.bins, " gives ", voxel_.bins + 1);
  const json& l = c.at("labels");
  labels_.th_i = l.at("th_i").get<double>();
  labels_.th_e = l.at("th_e").get<double>();
  labels_.confidence = distill_confidence_from_name(l.at("confidence").get<std::string>());
  labels_.ransac_threshold = l.at("ransac_threshold").get<double>();
  labels_.ransac_confidence = l.at("ransac_confidence").get<double>();
  labels_.check();
  keypoints_.top_k = l.at("top_k").get<int>();
  keypoints_.nms_radius = l.at("nms_radius").get<int>();
  keypoints_.check();
  margin_ = c.at("loss").at("margin").get<double>();
  if (!(margin_ >= 0)) fail("config", "'loss.margin' = ", margin_, " must be >= 0");
  batch_ = c.at("batch").get<int64_t>();
  if (batch_ < 1) fail("config", "'batch' = ", batch_, " must be >= 1");
  seed_ = c.at("seed").get<uint64_t>();
  precision_ = effective_precision(parse_precision(c.at("precision").get<std::string>(), "precision"));
  image_teacher_->eval();
  image_fast_ = std::make_unique<nn::FastSuperPoint>(*image_teacher_, precision_);
  // The EMA teacher starts as a copy of the initial weights.
  Rng unused(0);
  teacher_ = std::make_unique<nn::EventBranch>(student_->options(), unused);
  teacher_->copy_from(*student_);
  teacher_->set_precision(precision_);
  teacher_->eval();
  teacher_fast_ = std::make_unique<nn::FastEventBranch>(*teacher_, precision_);
  teacher_stale_ = false;
  EmaOptions eo;
  eo.momentum = c.at("ema").at("momentum").get<double>();
  eo.start_step = c.at("ema").at("start_step").get<long>();
  eo.check();
  ema_ = std::make_unique<Ema>(*teacher_, *student_, eo);
  const json& v = c.at("validation");
  if (!v.at("tasks").get<std::string>().empty())  // none: train without held-out figures (final.safetensors)
    validator_ = std::make_unique<PoseValidator>(v.at("tasks").get<std::string>(), v.at("limit").get<int>(),
                                                 v.at("top_k").get<int>(), voxel_);
  provenance_["data"] = data_->summary();
  provenance_["data"].erase("per_sequence");
  provenance_["data"]["roots"] = d.at("roots");
  if (dist::is_root())  // one line per job, not per rank
    std::fprintf(stderr, "[distill] %zu event slices (%lld us) from %d sequences; crops %dx%d; frame gap %d..%d\n",
               data_->size(), static_cast<long long>(to.window_us), data_->sequences(), crop_w_, crop_h_, to.min_gap,
               to.max_gap);
}

int64_t DistillStage::steps_per_epoch() const {
  return (static_cast<int64_t>(data_->size()) + batch_ - 1) / batch_;
}

std::vector<std::string> DistillStage::loss_names() const {
  return {"loss", "score", "desc", "teacher_matches", "student_matches", "kept_image", "kept_event", "labels",
          "f_success", "confidence", "events_kept"};
}

std::shared_ptr<const nn::Features> DistillStage::image_features(int s, int64_t j) const {
  std::lock_guard<std::mutex> lock(cache_mutex_);
  auto it = cache_.find({s, j});
  if (it != cache_.end()) return it->second;
  // Only the keypoints (positions, scores, descriptors) are labels; the dense maps (about 6 MB a
  // 512x512 frame, 10 GB over a 1600-frame target domain) are dropped before caching.
  nn::Features full = nn::extract_superpoint(*image_fast_, grey_tensor(data_->frame(s, j)), keypoints_);
  auto kept = std::make_shared<nn::Features>();
  kept->width = full.width;
  kept->height = full.height;
  kept->kp = std::move(full.kp);
  std::shared_ptr<const nn::Features> f = kept;
  cache_.emplace(std::make_pair(s, j), f);
  return f;
}

std::unique_ptr<Stage::Batch> DistillStage::make_batch(int64_t step) const {
  auto b = std::make_unique<DistillBatch>();
  const int64_t C = voxel_.bins + 1;
  const int64_t first = shard_.begin(batch_), B = shard_.size(batch_);  // this rank's samples
  b->xt = Tensor({B, C, crop_h_, crop_w_});
  b->xs = Tensor({B, C, crop_h_, crop_w_});
  const uint64_t N = data_->size();
  for (int64_t n = 0; n < B; ++n) {
    const uint64_t index = static_cast<uint64_t>(step * batch_ + first + n);
    Rng rng(sample_seed(seed_ ^ 0x3C6EF372FE94F82BULL, index));
    const TargetSample s = data_->sample(epoch_shuffled(seed_ ^ 0xA54FF53A5F1D36F1ULL, index, N), rng);
    const events::EventStream ev = data_->events(s);
    const int x0 = static_cast<int>(rng.below(static_cast<uint64_t>(ev.width - crop_w_ + 1)));
    const int y0 = static_cast<int>(rng.below(static_cast<uint64_t>(ev.height - crop_h_ + 1)));
    events::EventStream ec;
    ec.width = crop_w_;
    ec.height = crop_h_;
    for (size_t k = 0; k < ev.size(); ++k)
      if (ev.x[k] >= x0 && ev.x[k] < x0 + crop_w_ && ev.y[k] >= y0 && ev.y[k] < y0 + crop_h_)
        ec.push(static_cast<uint16_t>(ev.x[k] - x0), static_cast<uint16_t>(ev.y[k] - y0), ev.t[k], ev.p[k]);
    const Eigen::Matrix3d H = geometry::sample_homography(crop_w_, crop_h_, homography_, rng);
    std::array<double, 9> h9;
    for (int r = 0; r < 3; ++r)
      for (int q = 0; q < 3; ++q) h9[static_cast<size_t>(3 * r + q)] = H(r, q);
    events::WarpStats ws;
    const events::WarpedEvents warped = events::warp_events(ec, h9, crop_w_, crop_h_, &ws);
    put(b->xt, n, events::voxel_grid(ec, voxel_));
    put(b->xs, n, events::voxel_grid(warped, voxel_));
    b->H.push_back(H);
    b->image.push_back(image_features(s.sequence, s.frame));
    b->ransac_seed.push_back(sample_seed(seed_ ^ 0x510E527FADE682D1ULL, index));
    b->events += static_cast<double>(ec.size());
    b->kept_events += static_cast<double>(ws.kept);
  }
  return b;
}

std::vector<double> DistillStage::train_step(const Batch& batch) {
  const auto& b = static_cast<const DistillBatch&>(batch);
  const int64_t B = b.xs.dim(0), C = voxel_.bins + 1;
  std::vector<nn::Features> te(static_cast<size_t>(B));
  using clock = std::chrono::steady_clock;
  auto lap = [t = clock::now()](double& phase) mutable {  // adds the time since the previous lap
    const clock::time_point now = clock::now();
    phase += std::chrono::duration<double>(now - t).count();
    t = now;
  };
  ++phases_.steps;
  {  // the EMA teacher on the unwarped crops, no tape
    if (teacher_stale_) teacher_fast_->load(*teacher_, precision_), teacher_stale_ = false;
    for (int64_t n = 0; n < B; ++n) te[static_cast<size_t>(n)] = nn::extract_events(*teacher_fast_, slot(b.xt, n), keypoints_);
  }
  lap(phases_.teacher);
  const nn::EventBranchOutput out = student_->forward_all(ag::constant(b.xs));
  lap(phases_.student_forward);
  const Tensor& lg = out.logits.value();
  const Tensor& ds = out.descriptors.value();
  std::vector<PseudoLabels> labels(static_cast<size_t>(B));
  std::vector<const nn::Features*> image(static_cast<size_t>(B));
  double tm = 0, sm = 0, ki = 0, ke = 0, fs = 0, conf = 0;
  for (int64_t n = 0; n < B; ++n) image[static_cast<size_t>(n)] = b.image[static_cast<size_t>(n)].get();
  // Samples in parallel: each one's keypoints, matches and RANSAC (seeded per sample) depend on it
  // alone, so the labels are the serial loop's at any thread count; the sums below run in order.
  parallel_for(0, B, 1, [&](int64_t n0, int64_t n1) {
    for (int64_t n = n0; n < n1; ++n) {
      const Tensor mask = nn::dilate3x3(slot(b.xs, n).slice_batch(C - 1, C).reshape({crop_h_, crop_w_}));
      const nn::Features se = nn::finish_features(slot(lg, n), slot(ds, n), Padding{}, crop_h_, crop_w_, &mask, keypoints_);
      labels[static_cast<size_t>(n)] = pseudo_labels(te[static_cast<size_t>(n)], se, *image[static_cast<size_t>(n)],
                                                     b.H[static_cast<size_t>(n)], mask, labels_,
                                                     b.ransac_seed[static_cast<size_t>(n)]);
    }
  });
  for (int64_t n = 0; n < B; ++n) {
    const PseudoLabels& l = labels[static_cast<size_t>(n)];
    tm += static_cast<double>(l.teacher_matches);
    sm += static_cast<double>(l.student_matches);
    ki += static_cast<double>(l.kept_image);
    ke += static_cast<double>(l.kept_event);
    fs += l.f_success ? 1 : 0;
    for (double c : l.confidence) conf += c;
  }
  lap(phases_.labels);
  DistillLoss loss = distill_loss(out.logits, out.descriptors, labels, image, margin_);
  lap(phases_.loss);
  if (!shard_.whole()) {  // one rank of R: its share of the global batch's loss; the global figures
    const double nl = static_cast<double>(loss.labels);
    std::vector<double> g = {tm, sm, ki, ke, fs, conf, nl, static_cast<double>(B), loss.score * nl, loss.desc * nl,
                             b.events, b.kept_events};
    sum_over_ranks(g);
    const double N = g[6], Bg = g[7];
    if (N > 0) {
      const ag::Var mine = loss.labels > 0 ? ag::scale(loss.total, static_cast<float>(nl / N)) : ag::Var();
      anchored_loss(mine, {out.logits, out.descriptors}).backward();  // every rank runs the backward
    }
    lap(phases_.backward);  // with the figures' sum over the ranks
    const double score = N > 0 ? g[8] / N : 0.0, desc = N > 0 ? g[9] / N : 0.0;
    return {score + desc, score, desc, g[0] / Bg, g[1] / Bg, g[2] / Bg, g[3] / Bg, N / Bg, g[4] / Bg,
            N > 0 ? g[5] / N : 0.0, g[10] > 0 ? g[11] / g[10] : 0.0};
  }
  if (loss.labels > 0) loss.total.backward();
  lap(phases_.backward);
  const double Bd = static_cast<double>(B);
  return {loss.total.value()[0], loss.score, loss.desc, tm / Bd, sm / Bd, ki / Bd, ke / Bd,
          static_cast<double>(loss.labels) / Bd, fs / Bd,
          loss.labels > 0 ? conf / static_cast<double>(loss.labels) : 0.0,
          b.events > 0 ? b.kept_events / b.events : 0.0};
}

std::vector<double> DistillStage::validate() {
  if (!validator_) fail("distill", "no 'validation.tasks' configured: nothing to validate on");
  return validator_->run(*student_, *image_teacher_, precision_);
}

}  // namespace evn::train
