#pragma once
// The building blocks: Conv2d, BatchNorm2d, ReLU, MaxPool2d, Sequential (PyTorch names/semantics).
#include <memory>
#include <vector>

#include "core/batchnorm.h"
#include "core/conv2d.h"
#include "core/rng.h"
#include "nn/module.h"

namespace evn::nn {

struct Conv2dOptions {
  int64_t in_channels = 0, out_channels = 0, kernel = 3, stride = 1, padding = 1;
  bool bias = true;
  void check() const;
};

// weight [out, in, k, k], bias [out]; PyTorch's default init U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
class Conv2d : public Module {
 public:
  Conv2d(const Conv2dOptions& o, Rng& rng);
  Var forward(const Var& x) override;
  const Conv2dOptions& options() const { return opt_; }
  Var& weight() { return *w_; }
  Var& bias() { return *b_; }

 private:
  Conv2dOptions opt_;
  Var* w_;
  Var* b_ = nullptr;
  Var no_bias_;
};

// He (Kaiming) normal initialisation of every convolution below `m`: weight ~ N(0, 2 / fan_in),
// bias 0. PyTorch's default U(+-1/sqrt(fan_in)) shrinks activations ~1.7x per ReLU layer, which
// leaves a from-scratch network without BatchNorm (SuperPoint) on a long plateau.
void he_init(Module& m, Rng& rng);

class BatchNorm2d : public Module {
 public:
  explicit BatchNorm2d(int64_t channels, BatchNormParams p = {});
  Var forward(const Var& x) override;
  Var& weight() { return *gamma_; }
  Var& bias() { return *beta_; }
  Tensor& running_mean() { return *rm_; }
  Tensor& running_var() { return *rv_; }
  const BatchNormParams& params() const { return p_; }
  // Counts one training batch (num_batches_tracked), for fused callers that bypass forward().
  void count_batch() { (*nbt_)[0] += 1; }

 private:
  BatchNormParams p_;
  Var* gamma_;
  Var* beta_;
  Tensor* rm_;
  Tensor* rv_;
  TensorT<int64_t>* nbt_;
};

class ReLU : public Module {
 public:
  Var forward(const Var& x) override;
};

class MaxPool2d : public Module {  // 2x2, stride 2
 public:
  Var forward(const Var& x) override;
};

class Sequential : public Module {
 public:
  Sequential() = default;
  // Children are named "0", "1", ... in order.
  Sequential& add(std::shared_ptr<Module> m);
  Var forward(const Var& x) override;
  size_t size() const { return mods_.size(); }
  Module& operator[](size_t i) { return *mods_.at(i); }

 private:
  std::vector<std::shared_ptr<Module>> mods_;
};

// Conv2d -> ReLU -> BatchNorm2d (children "0", "1", "2": EI-Nexus' vgg_block names). In train mode
// the three run as one fused op (ag::conv_relu_bn_train: same values, a third of the saved
// activations); in eval mode as the plain sequence.
class VggBlock : public Sequential {
 public:
  VggBlock(std::shared_ptr<Conv2d> conv, std::shared_ptr<BatchNorm2d> bn);
  Var forward(const Var& x) override;
  // maxpool2x2(forward(x)); in train mode one fused op (ag::conv_relu_bn_pool_train).
  Var forward_pooled(const Var& x);

 private:
  Var train_forward(const Var& x, bool pool);
  std::shared_ptr<Conv2d> conv_;
  std::shared_ptr<BatchNorm2d> bn_;
};

}  // namespace evn::nn
