#include "nn/event_branch.h"

#include "autograd/ops.h"

namespace evn::nn {

void EventBranchOptions::check() const {
  if (in_channels < 1 || descriptor_dim < 1)
    fail("EventBranch", "invalid options in_channels=", in_channels, " descriptor_dim=", descriptor_dim);
}

namespace {
std::shared_ptr<Conv2d> conv(int64_t in, int64_t out, int64_t k, Rng& rng) {
  return std::make_shared<Conv2d>(Conv2dOptions{in, out, k, 1, k / 2, true}, rng);
}
// Conv3x3 -> ReLU -> BN: children 0, 1, 2 as in EI-Nexus vgg_block.
std::shared_ptr<Sequential> vgg_block(int64_t in, int64_t out, Rng& rng) {
  return std::make_shared<VggBlock>(conv(in, out, 3, rng), std::make_shared<BatchNorm2d>(out));
}
std::shared_ptr<Sequential> pair(int64_t in, int64_t out, Rng& rng) {
  auto s = std::make_shared<Sequential>();
  s->add(vgg_block(in, out, rng)).add(vgg_block(out, out, rng));
  return s;
}
std::shared_ptr<Sequential> head_out(int64_t in, int64_t out, Rng& rng) {  // 1x1 conv + BN
  auto s = std::make_shared<Sequential>();
  s->add(conv(in, out, 1, rng)).add(std::make_shared<BatchNorm2d>(out));
  return s;
}

// A pair's second block and the max-pool after it run as one op in training (nn::VggBlock).
Var pair_pooled(Sequential& s, const Var& x) {
  auto* second = dynamic_cast<VggBlock*>(&s[1]);
  if (!second) fail("EventBranch", "a backbone pair's second module is not a VggBlock");
  return second->forward_pooled(s[0].forward(x));
}

struct Named : Module {  // a plain container for state_dict prefixes
  Var forward(const Var&) override { fail("EventBranch", "container module has no forward"); }
  template <class M>
  std::shared_ptr<M> add(const std::string& n, std::shared_ptr<M> m) { return register_module(n, m); }
};
}  // namespace

EventBranch::EventBranch(const EventBranchOptions& o, Rng& rng) : opt_(o) {
  o.check();
  auto backbone = register_module("backbone", std::make_shared<Named>());
  l1_ = backbone->add("l1", pair(o.in_channels, 64, rng));
  l2_ = backbone->add("l2", pair(64, 64, rng));
  l3_ = backbone->add("l3", pair(64, 128, rng));
  l4_ = backbone->add("l4", pair(128, 128, rng));
  auto det = register_module("detector_head", std::make_shared<Named>());
  det1_ = det->add("_detH1", vgg_block(128, 256, rng));
  det2_ = det->add("_detH2", head_out(256, 65, rng));
  auto des = register_module("descriptor_head", std::make_shared<Named>());
  des1_ = des->add("_desH1", vgg_block(128, 256, rng));
  des2_ = des->add("_desH2", head_out(256, o.descriptor_dim, rng));
  if (o.latent_adapter) {
    adapter_ = std::make_shared<Sequential>();
    adapter_->add(conv(128, 128, 3, rng)).add(std::make_shared<BatchNorm2d>(128))
        .add(std::make_shared<ReLU>()).add(conv(128, 128, 1, rng)).add(std::make_shared<BatchNorm2d>(128));
    register_module("latent_adapter", adapter_);
  }
}

EventBranchOutput EventBranch::forward_all(const Var& x) {
  const Shape& s = x.shape();
  if (s.size() != 4 || s[1] != opt_.in_channels || s[2] % 8 || s[3] % 8)
    fail("EventBranch", "input ", shape_str(s), " must be [N,", opt_.in_channels,
         ",H,W] with H and W multiples of 8 (pad first)");
  Var h = pair_pooled(*l1_, x);
  h = pair_pooled(*l2_, h);
  h = pair_pooled(*l3_, h);
  EventBranchOutput out;
  out.features = l4_->forward(h);
  out.logits = det2_->forward(det1_->forward(out.features));
  out.descriptors = des2_->forward(des1_->forward(out.features));
  out.latent = adapter_ ? adapter_->forward(out.features) : out.features;
  return out;
}

double EventBranch::forward_flops(int64_t N, int64_t H, int64_t W) const {
  auto c = [&](int64_t in, int64_t out, int64_t k, int64_t h, int64_t w) {
    return 2.0 * N * h * w * out * in * k * k;
  };
  double f = c(opt_.in_channels, 64, 3, H, W) + c(64, 64, 3, H, W);
  f += 2 * c(64, 64, 3, H / 2, W / 2);
  f += c(64, 128, 3, H / 4, W / 4) + c(128, 128, 3, H / 4, W / 4);
  const int64_t h8 = H / 8, w8 = W / 8;
  f += 2 * c(128, 128, 3, h8, w8);
  f += c(128, 256, 3, h8, w8) + c(256, 65, 1, h8, w8);
  f += c(128, 256, 3, h8, w8) + c(256, opt_.descriptor_dim, 1, h8, w8);
  if (opt_.latent_adapter) f += c(128, 128, 3, h8, w8) + c(128, 128, 1, h8, w8);
  return f;
}

double EventBranch::train_flops(int64_t N, int64_t H, int64_t W) const {
  const double first = 2.0 * N * H * W * 64 * opt_.in_channels * 9;
  return 3 * forward_flops(N, H, W) - first;
}

}  // namespace evn::nn
