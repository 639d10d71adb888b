#pragma once
// SuperPoint (DeTone et al. 2018), the MagicLeap layout (METHOD.md B 1.2): no BatchNorm, every conv
// with bias, ReLU after every conv but convPb / convDb, 2x2 max-pools after conv1b, conv2b, conv3b.
// Parameter names are the original state_dict keys (conv1a.weight ... convDb.bias), so the
// original superpoint_v1.pth loads as is. Input [N,1,H,W] grayscale / 255, H and W multiples of 8.
#include <memory>

#include "nn/layers.h"

namespace evn::nn {

struct SuperPointOutput {
  Var features;     // conv4b after ReLU [N,128,H/8,W/8]
  Var logits;       // convPb [N,65,H/8,W/8]
  Var descriptors;  // convDb, raw (not normalised) [N,256,H/8,W/8]
};

class SuperPoint : public Module {
 public:
  explicit SuperPoint(Rng& rng);
  SuperPointOutput forward_all(const Var& x);
  Var forward(const Var& x) override { return forward_all(x).logits; }
  // Encoder + detector head only (MagicPoint training: the descriptor head is not computed).
  Var forward_detector(const Var& x);
  static constexpr int64_t kParameters = 1'300'865;

 private:
  Var encode(const Var& x);  // conv1a .. conv4b with ReLUs and pools
  std::shared_ptr<Conv2d> c1a_, c1b_, c2a_, c2b_, c3a_, c3b_, c4a_, c4b_, cPa_, cPb_, cDa_, cDb_;
};

}  // namespace evn::nn
