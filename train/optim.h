#pragma once
// Optimizers with PyTorch semantics, over a fixed list of parameters (state saved by index).
//   Adam:  g += wd * p (coupled L2);  AdamW: p *= 1 - lr * wd (decoupled), then the Adam update
//   m = b1 m + (1-b1) g; v = b2 v + (1-b2) g^2; p -= lr/(1-b1^t) * m / (sqrt(v)/sqrt(1-b2^t) + eps)
//   SGD:   g += wd * p; buf = g (first step) or momentum*buf + (1-dampening) g; p -= lr * buf
//          (nesterov: p -= lr * (g + momentum * buf)).
#include <string>
#include <vector>

#include "autograd/var.h"
#include "core/safetensors.h"

namespace evn::train {

using ag::Var;

struct AdamOptions {
  double lr = 1e-3, beta1 = 0.9, beta2 = 0.999, eps = 1e-8, weight_decay = 0.0;
  void check() const;
};

struct SgdOptions {
  double lr = 1e-2, momentum = 0.0, dampening = 0.0, weight_decay = 0.0;
  bool nesterov = false;
  void check() const;
};

class Optimizer {
 public:
  explicit Optimizer(std::vector<Var> params) : params_(std::move(params)) {}
  virtual ~Optimizer() = default;
  virtual void step() = 0;  // parameters without a gradient are skipped (as in PyTorch)
  void zero_grad();
  virtual double lr() const = 0;
  virtual void set_lr(double lr) = 0;
  int64_t steps() const { return step_; }
  // State (moments, step count) under `prefix`, for checkpoints.
  virtual void save_state(SafeTensors& st, const std::string& prefix) const = 0;
  virtual void load_state(const SafeTensors& st, const std::string& prefix) = 0;
  const std::vector<Var>& params() const { return params_; }

 protected:
  std::vector<Var> params_;
  int64_t step_ = 0;
};

class Adam : public Optimizer {
 public:
  // decoupled = true gives AdamW.
  Adam(std::vector<Var> params, const AdamOptions& o, bool decoupled = false);
  void step() override;
  double lr() const override { return o_.lr; }
  void set_lr(double lr) override { o_.lr = lr; }
  void save_state(SafeTensors& st, const std::string& prefix) const override;
  void load_state(const SafeTensors& st, const std::string& prefix) override;

 private:
  AdamOptions o_;
  bool decoupled_;
  std::vector<Tensor> m_, v_;
  std::vector<int64_t> t_;  // per-parameter step (a parameter may miss steps without grad)
};

class AdamW : public Adam {
 public:
  AdamW(std::vector<Var> params, AdamOptions o) : Adam(std::move(params), o, true) {}
};

class Sgd : public Optimizer {
 public:
  Sgd(std::vector<Var> params, const SgdOptions& o);
  void step() override;
  double lr() const override { return o_.lr; }
  void set_lr(double lr) override { o_.lr = lr; }
  void save_state(SafeTensors& st, const std::string& prefix) const override;
  void load_state(const SafeTensors& st, const std::string& prefix) override;

 private:
  SgdOptions o_;
  std::vector<Tensor> buf_;
};

// Scales all gradients so their global L2 norm is at most max_norm (PyTorch clip_grad_norm_,
// factor max_norm / (norm + 1e-6)); returns the norm before clipping.
double clip_grad_norm(const std::vector<Var>& params, double max_norm);

}  // namespace evn::train
