#include "nn/superpoint.h"

#include "autograd/ops.h"

namespace evn::nn {

SuperPoint::SuperPoint(Rng& rng) {
  auto conv = [&](const char* name, int64_t in, int64_t out, int64_t k) {
    return register_module(name, std::make_shared<Conv2d>(Conv2dOptions{in, out, k, 1, k / 2, true}, rng));
  };
  c1a_ = conv("conv1a", 1, 64, 3);
  c1b_ = conv("conv1b", 64, 64, 3);
  c2a_ = conv("conv2a", 64, 64, 3);
  c2b_ = conv("conv2b", 64, 64, 3);
  c3a_ = conv("conv3a", 64, 128, 3);
  c3b_ = conv("conv3b", 128, 128, 3);
  c4a_ = conv("conv4a", 128, 128, 3);
  c4b_ = conv("conv4b", 128, 128, 3);
  cPa_ = conv("convPa", 128, 256, 3);
  cPb_ = conv("convPb", 256, 65, 1);
  cDa_ = conv("convDa", 128, 256, 3);
  cDb_ = conv("convDb", 256, 256, 1);
}

Var SuperPoint::encode(const Var& x) {
  const Shape& s = x.value().shape();
  if (s.size() != 4 || s[1] != 1 || s[2] % 8 || s[3] % 8)
    fail("SuperPoint", "input must be [N,1,H,W] with H, W multiples of 8, got ", shape_str(s));
  using ag::relu;
  Var h = relu(c1b_->forward(relu(c1a_->forward(x))));
  h = relu(c2b_->forward(relu(c2a_->forward(ag::maxpool2x2(h)))));
  h = relu(c3b_->forward(relu(c3a_->forward(ag::maxpool2x2(h)))));
  return relu(c4b_->forward(relu(c4a_->forward(ag::maxpool2x2(h)))));
}

Var SuperPoint::forward_detector(const Var& x) { return cPb_->forward(ag::relu(cPa_->forward(encode(x)))); }

SuperPointOutput SuperPoint::forward_all(const Var& x) {
  using ag::relu;
  const Var h = encode(x);
  SuperPointOutput o;
  o.features = h;
  o.logits = cPb_->forward(relu(cPa_->forward(h)));
  o.descriptors = cDb_->forward(relu(cDa_->forward(h)));
  return o;
}

}  // namespace evn::nn
