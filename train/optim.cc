#include "train/optim.h"

#include <cmath>

#include "core/parallel.h"

namespace evn::train {

void AdamOptions::check() const {
  if (!(lr >= 0) || !(beta1 >= 0 && beta1 < 1) || !(beta2 >= 0 && beta2 < 1) || !(eps > 0) ||
      !(weight_decay >= 0))
    fail("Adam", "invalid options lr=", lr, " betas=(", beta1, ", ", beta2, ") eps=", eps,
         " weight_decay=", weight_decay);
}

void SgdOptions::check() const {
  if (!(lr >= 0) || !(momentum >= 0) || !(weight_decay >= 0) || (nesterov && (momentum <= 0 || dampening != 0)))
    fail("SGD", "invalid options lr=", lr, " momentum=", momentum, " dampening=", dampening,
         " weight_decay=", weight_decay, " nesterov=", nesterov);
}

void Optimizer::zero_grad() {
  for (auto& p : params_) p.grad() = Tensor();
}

Adam::Adam(std::vector<Var> params, const AdamOptions& o, bool decoupled)
    : Optimizer(std::move(params)), o_(o), decoupled_(decoupled) {
  o.check();
  for (auto& p : params_) {
    m_.emplace_back(p.value().shape());
    v_.emplace_back(p.value().shape());
    t_.push_back(0);
  }
}

void Adam::step() {
  ++step_;
  const float b1 = static_cast<float>(o_.beta1), b2 = static_cast<float>(o_.beta2);
  const float lr = static_cast<float>(o_.lr), wd = static_cast<float>(o_.weight_decay);
  const float eps = static_cast<float>(o_.eps);
  for (size_t k = 0; k < params_.size(); ++k) {
    Var& p = params_[k];
    if (!p.grad().defined()) continue;
    const int64_t t = ++t_[k];
    const float bc1 = static_cast<float>(1 - std::pow(o_.beta1, static_cast<double>(t)));
    const float bc2s = static_cast<float>(std::sqrt(1 - std::pow(o_.beta2, static_cast<double>(t))));
    const float step_size = lr / bc1;
    float* w = p.value().data();
    const float* g0 = p.grad().data();
    float* m = m_[k].data();
    float* v = v_[k].data();
    // One loop per weight-decay form, with the constants as the lambda's own copies: read through
    // references, every store to w, m, v might alias them and the loop would not vectorise
    // (optim.cc builds with -fno-math-errno so that the sqrt does not block it either).
    const int mode = decoupled_ ? 0 : wd != 0.f ? 1 : 2;
    parallel_for(0, p.value().numel(), 1 << 14, [w, g0, m, v, mode, b1, b2, lr, wd, eps, bc2s, step_size](int64_t a, int64_t b) {
      float* __restrict wr = w;
      float* __restrict mr = m;
      float* __restrict vr = v;
      const float* __restrict gr = g0;
      auto update = [&](int64_t i, float g) {
        mr[i] = b1 * mr[i] + (1.f - b1) * g;
        vr[i] = b2 * vr[i] + (1.f - b2) * g * g;
        wr[i] -= step_size * mr[i] / (std::sqrt(vr[i]) / bc2s + eps);
      };
      const float keep = 1.f - lr * wd;
      if (mode == 0) {
        for (int64_t i = a; i < b; ++i) {
          wr[i] *= keep;
          update(i, gr[i]);
        }
      } else if (mode == 1) {
        for (int64_t i = a; i < b; ++i) update(i, gr[i] + wd * wr[i]);
      } else {
        for (int64_t i = a; i < b; ++i) update(i, gr[i]);
      }
    });
  }
}

void Adam::save_state(SafeTensors& st, const std::string& prefix) const {
  TensorT<int64_t> ts({static_cast<int64_t>(t_.size()) + 1});
  for (size_t k = 0; k < t_.size(); ++k) {
    st.put(prefix + std::to_string(k) + ".exp_avg", m_[k]);
    st.put(prefix + std::to_string(k) + ".exp_avg_sq", v_[k]);
    ts[static_cast<int64_t>(k)] = t_[k];
  }
  ts[static_cast<int64_t>(t_.size())] = step_;
  st.put_i64(prefix + "steps", ts);
}

void Adam::load_state(const SafeTensors& st, const std::string& prefix) {
  TensorT<int64_t> ts = st.get_i64(prefix + "steps");
  if (ts.numel() != static_cast<int64_t>(t_.size()) + 1)
    fail("Adam", "checkpoint holds state for ", ts.numel() - 1, " parameters, optimizer has ", t_.size());
  for (size_t k = 0; k < t_.size(); ++k) {
    Tensor m = st.get(prefix + std::to_string(k) + ".exp_avg");
    Tensor v = st.get(prefix + std::to_string(k) + ".exp_avg_sq");
    if (m.shape() != m_[k].shape() || v.shape() != v_[k].shape())
      fail("Adam", "state of parameter ", k, " has shape ", shape_str(m.shape()), ", expected ",
           shape_str(m_[k].shape()));
    m_[k].copy_from(m);
    v_[k].copy_from(v);
    t_[k] = ts[static_cast<int64_t>(k)];
  }
  step_ = ts[static_cast<int64_t>(t_.size())];
}

Sgd::Sgd(std::vector<Var> params, const SgdOptions& o) : Optimizer(std::move(params)), o_(o) {
  o.check();
  buf_.resize(params_.size());
}

void Sgd::step() {
  ++step_;
  const float lr = static_cast<float>(o_.lr), wd = static_cast<float>(o_.weight_decay);
  const float mom = static_cast<float>(o_.momentum), damp = static_cast<float>(o_.dampening);
  for (size_t k = 0; k < params_.size(); ++k) {
    Var& p = params_[k];
    if (!p.grad().defined()) continue;
    float* w = p.value().data();
    const float* g0 = p.grad().data();
    const int64_t n = p.value().numel();
    const bool first = !buf_[k].defined();
    if (mom != 0.f && first) buf_[k] = Tensor(p.value().shape());
    float* b = mom != 0.f ? buf_[k].data() : nullptr;
    for (int64_t i = 0; i < n; ++i) {
      float g = g0[i] + wd * w[i];
      if (b) {
        b[i] = first ? g : mom * b[i] + (1.f - damp) * g;
        g = o_.nesterov ? g + mom * b[i] : b[i];
      }
      w[i] -= lr * g;
    }
  }
}

void Sgd::save_state(SafeTensors& st, const std::string& prefix) const {
  TensorT<int64_t> flags({static_cast<int64_t>(buf_.size()) + 1});
  for (size_t k = 0; k < buf_.size(); ++k) {
    flags[static_cast<int64_t>(k)] = buf_[k].defined();
    if (buf_[k].defined()) st.put(prefix + std::to_string(k) + ".momentum_buffer", buf_[k]);
  }
  flags[static_cast<int64_t>(buf_.size())] = step_;
  st.put_i64(prefix + "steps", flags);
}

void Sgd::load_state(const SafeTensors& st, const std::string& prefix) {
  TensorT<int64_t> flags = st.get_i64(prefix + "steps");
  if (flags.numel() != static_cast<int64_t>(buf_.size()) + 1)
    fail("SGD", "checkpoint holds state for ", flags.numel() - 1, " parameters, optimizer has ", buf_.size());
  for (size_t k = 0; k < buf_.size(); ++k)
    buf_[k] = flags[static_cast<int64_t>(k)] ? st.get(prefix + std::to_string(k) + ".momentum_buffer") : Tensor();
  step_ = flags[static_cast<int64_t>(buf_.size())];
}

double clip_grad_norm(const std::vector<Var>& params, double max_norm) {
  if (!(max_norm > 0)) fail("clip_grad_norm", "max_norm must be > 0, got ", max_norm);
  double ss = 0;
  for (const auto& p : params) {
    if (!p.grad().defined()) continue;
    for (int64_t i = 0; i < p.grad().numel(); ++i) ss += static_cast<double>(p.grad()[i]) * p.grad()[i];
  }
  const double norm = std::sqrt(ss);
  const double coef = max_norm / (norm + 1e-6);
  if (coef < 1) {
    for (auto p : params) {
      if (!p.grad().defined()) continue;
      for (int64_t i = 0; i < p.grad().numel(); ++i) p.grad()[i] = static_cast<float>(p.grad()[i] * coef);
    }
  }
  return norm;
}

}  // namespace evn::train
