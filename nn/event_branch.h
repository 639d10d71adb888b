#pragma once
// The event branch layer stack (METHOD.md A2, EI-Nexus VGGExtractor with 17 input channels):
// vgg block = Conv3x3(bias) -> ReLU -> BatchNorm; backbone l1..l4 (64,64,128,128) with 2x2
// max-pools between; heads: 3x3 ->256 block, then 1x1 conv + BN (no activation).
// Input [N,17,H,W] with H, W multiples of 8; outputs at 1/8: logits [N,65], descriptors [N,256].
#include <memory>

#include "nn/layers.h"

namespace evn::nn {

struct EventBranchOptions {
  int64_t in_channels = 17;   // 16 voxel bins + binary event mask
  int64_t descriptor_dim = 256;
  bool latent_adapter = false;  // 3x3 128->128 + BN + ReLU, 1x1 128->128 + BN, for the latent loss
  void check() const;
};

struct EventBranchOutput {
  Var features;     // l4 output after BN [N,128,H/8,W/8]
  Var logits;       // [N,65,H/8,W/8]
  Var descriptors;  // raw (not normalised) [N,256,H/8,W/8]
  Var latent;       // adapter(features) when enabled, else features
};

class EventBranch : public Module {
 public:
  EventBranch(const EventBranchOptions& o, Rng& rng);
  EventBranchOutput forward_all(const Var& x);
  Var forward(const Var& x) override { return forward_all(x).logits; }
  const EventBranchOptions& options() const { return opt_; }
  // Convolution FLOPs (2 x MACs) of one forward pass at this input size, and of a training step
  // (forward + grad input + grad weight, no grad input for the first conv).
  double forward_flops(int64_t N, int64_t H, int64_t W) const;
  double train_flops(int64_t N, int64_t H, int64_t W) const;

 private:
  EventBranchOptions opt_;
  std::shared_ptr<Sequential> l1_, l2_, l3_, l4_, det1_, det2_, des1_, des2_, adapter_;
};

}  // namespace evn::nn
