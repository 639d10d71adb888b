#include "nn/layers.h"

#include <cmath>

#include "autograd/ops.h"

namespace evn::nn {

void Conv2dOptions::check() const {
  if (in_channels < 1 || out_channels < 1 || kernel < 1 || stride < 1 || padding < 0)
    fail("Conv2d", "invalid options in=", in_channels, " out=", out_channels, " kernel=", kernel,
         " stride=", stride, " padding=", padding);
}

void he_init(Module& m, Rng& rng) {
  for (auto& [name, p] : m.named_parameters()) {
    Tensor& v = p->var.value();
    const bool weight = name.size() > 7 && name.compare(name.size() - 7, 7, ".weight") == 0;
    const bool bias = name.size() > 5 && name.compare(name.size() - 5, 5, ".bias") == 0;
    if (weight && v.ndim() == 4) {
      const double sd = std::sqrt(2.0 / static_cast<double>(v.shape()[1] * v.shape()[2] * v.shape()[3]));
      for (int64_t i = 0; i < v.numel(); ++i) v[i] = static_cast<float>(sd * rng.normal());
    } else if (bias && v.ndim() == 1) {
      v.fill(0.f);
    }
  }
}

Conv2d::Conv2d(const Conv2dOptions& o, Rng& rng) : opt_(o) {
  o.check();
  const int64_t fan_in = o.in_channels * o.kernel * o.kernel;
  const double bound = 1.0 / std::sqrt(static_cast<double>(fan_in));
  Tensor w = Tensor::empty({o.out_channels, o.in_channels, o.kernel, o.kernel});
  for (int64_t i = 0; i < w.numel(); ++i) w[i] = static_cast<float>(rng.uniform(-bound, bound));
  w_ = &register_parameter("weight", std::move(w));
  if (o.bias) {
    Tensor b = Tensor::empty({o.out_channels});
    for (int64_t i = 0; i < b.numel(); ++i) b[i] = static_cast<float>(rng.uniform(-bound, bound));
    b_ = &register_parameter("bias", std::move(b));
  }
}

Var Conv2d::forward(const Var& x) {
  if (x.shape().size() != 4 || x.shape()[1] != opt_.in_channels)
    fail("Conv2d", "input ", shape_str(x.shape()), " does not have ", opt_.in_channels, " channels (NCHW)");
  return ag::conv2d(x, *w_, b_ ? *b_ : no_bias_,
                    Conv2dParams{opt_.stride, opt_.stride, opt_.padding, opt_.padding}, precision());
}

BatchNorm2d::BatchNorm2d(int64_t c, BatchNormParams p) : p_(p) {
  p.check();
  if (c < 1) fail("BatchNorm2d", "channels must be >= 1, got ", c);
  gamma_ = &register_parameter("weight", Tensor::full({c}, 1.f));
  beta_ = &register_parameter("bias", Tensor({c}));
  rm_ = &register_buffer("running_mean", Tensor({c}));
  rv_ = &register_buffer("running_var", Tensor::full({c}, 1.f));
  nbt_ = &register_int_buffer("num_batches_tracked", TensorT<int64_t>(Shape{}));
}

Var BatchNorm2d::forward(const Var& x) {
  if (x.shape().size() != 4 || x.shape()[1] != gamma_->value().numel())
    fail("BatchNorm2d", "input ", shape_str(x.shape()), " does not have ", gamma_->value().numel(), " channels");
  // Like PyTorch, train mode updates running stats even under no-grad; eval never does.
  if (training()) (*nbt_)[0] += 1;
  return ag::batchnorm2d(x, *gamma_, *beta_, rm_, rv_, training(), p_);
}

Var ReLU::forward(const Var& x) { return ag::relu(x); }
Var MaxPool2d::forward(const Var& x) { return ag::maxpool2x2(x); }

Sequential& Sequential::add(std::shared_ptr<Module> m) {
  register_module(std::to_string(mods_.size()), m);
  mods_.push_back(std::move(m));
  return *this;
}

VggBlock::VggBlock(std::shared_ptr<Conv2d> conv, std::shared_ptr<BatchNorm2d> bn) : conv_(conv), bn_(bn) {
  add(conv).add(std::make_shared<ReLU>()).add(bn);
}

Var VggBlock::forward(const Var& x) {
  if (!training()) return Sequential::forward(x);
  return train_forward(x, false);
}

Var VggBlock::forward_pooled(const Var& x) {
  if (!training()) return ag::maxpool2x2(Sequential::forward(x));
  return train_forward(x, true);
}

Var VggBlock::train_forward(const Var& x, bool pool) {
  const Conv2dOptions& o = conv_->options();
  if (x.shape().size() != 4 || x.shape()[1] != o.in_channels)
    fail("Conv2d", "input ", shape_str(x.shape()), " does not have ", o.in_channels, " channels (NCHW)");
  bn_->count_batch();
  auto op = pool ? ag::conv_relu_bn_pool_train<float> : ag::conv_relu_bn_train<float>;
  return op(x, conv_->weight(), o.bias ? conv_->bias() : Var(), bn_->weight(), bn_->bias(), &bn_->running_mean(),
            &bn_->running_var(), Conv2dParams{o.stride, o.stride, o.padding, o.padding}, bn_->params(), precision());
}

Var Sequential::forward(const Var& x) {
  Var h = x;
  for (auto& m : mods_) h = m->forward(h);
  return h;
}

}  // namespace evn::nn
