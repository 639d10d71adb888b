#include "train/synthetic_step.h"

#include <cmath>

#include "autograd/ops.h"

namespace evn::train {

void SyntheticStepOptions::check() const {
  if (batch < 1 || height < 8 || width < 8 || height % 8 || width % 8)
    fail("synthetic_step", "batch ", batch, " and size ", height, "x", width,
         " invalid: need batch >= 1 and height, width positive multiples of 8");
  if (!(event_density > 0 && event_density <= 1)) fail("synthetic_step", "event_density ", event_density, " not in (0, 1]");
}

SyntheticStep::SyntheticStep(const SyntheticStepOptions& o) : o_(o), rng_(o.seed) {
  o.check();
  model_ = std::make_unique<nn::EventBranch>(nn::EventBranchOptions{}, rng_);
  model_->set_precision(effective_precision(o.precision));
  AdamOptions ao;
  ao.lr = o.lr;
  ao.weight_decay = 1e-5;
  opt_ = std::make_unique<AdamW>(model_->trainable_parameters(), ao);
  const int64_t B = o.batch, H = o.height, W = o.width, Hc = H / 8, Wc = W / 8;
  // Input: 16 voxel bins with values at event pixels, channel 16 the binary mask.
  input_ = Tensor({B, 17, H, W});
  std::vector<uint8_t> cell_has(static_cast<size_t>(B * Hc * Wc), 0);
  for (int64_t n = 0; n < B; ++n)
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x) {
        if (rng_.uniform() >= o.event_density) continue;
        for (int64_t c = 0; c < 16; ++c) input_[((n * 17 + c) * H + y) * W + x] = static_cast<float>(rng_.normal());
        input_[((n * 17 + 16) * H + y) * W + x] = 1.f;
        cell_has[static_cast<size_t>((n * Hc + y / 8) * Wc + x / 8)] = 1;
      }
  // Targets: a keypoint class per cell (dustbin 64 where no event), a unit descriptor per cell.
  onehot_ = Tensor({B, 65, Hc, Wc});
  target_desc_ = Tensor({B, 256, Hc, Wc});
  for (int64_t n = 0; n < B; ++n)
    for (int64_t i = 0; i < Hc * Wc; ++i) {
      const int64_t label = cell_has[static_cast<size_t>(n * Hc * Wc + i)] ? static_cast<int64_t>(rng_.below(64)) : 64;
      onehot_[(n * 65 + label) * Hc * Wc + i] = 1.f;
      double ss = 0;
      for (int64_t c = 0; c < 256; ++c) {
        const double v = rng_.normal();
        target_desc_[(n * 256 + c) * Hc * Wc + i] = static_cast<float>(v);
        ss += v * v;
      }
      for (int64_t c = 0; c < 256; ++c) target_desc_[(n * 256 + c) * Hc * Wc + i] /= static_cast<float>(std::sqrt(ss));
    }
}

double SyntheticStep::step() {
  model_->train();
  const double cells = static_cast<double>(o_.batch * (o_.height / 8) * (o_.width / 8));
  nn::EventBranchOutput out = model_->forward_all(ag::Var(input_));
  // Detector: mean cross-entropy over cells; descriptors: mean (1 - cosine) to the targets.
  ag::Var ce = ag::scale(ag::masked_sum(ag::log_softmax_channels(out.logits), onehot_), static_cast<float>(-1.0 / cells));
  ag::Var cos = ag::masked_sum(ag::l2_normalize_channels(out.descriptors), target_desc_);
  ag::Var loss = ag::add(ce, ag::add_scalar(ag::scale(cos, static_cast<float>(-1.0 / cells)), 1.f));
  const double value = loss.value()[0];
  opt_->zero_grad();
  loss.backward();
  opt_->step();
  return value;
}

double SyntheticStep::train_gflop() const {
  return model_->train_flops(o_.batch, o_.height, o_.width) / 1e9;
}

}  // namespace evn::train
