#include "train/convergence.h"

#include <cmath>
#include <memory>

#include "autograd/ops.h"
#include "core/rng.h"
#include "nn/event_branch.h"
#include "train/optim.h"

namespace evn::train {

void ConvergenceOptions::check() const {
  if (steps < 1 || batch < 1 || height < 8 || width < 8 || height % 8 || width % 8)
    fail("convergence", "steps ", steps, ", batch ", batch, ", size ", height, "x", width,
         " invalid: need steps, batch >= 1 and height, width positive multiples of 8");
  if (!(event_density > 0 && event_density <= 1)) fail("convergence", "event_density ", event_density, " not in (0, 1]");
  if (!(lr > 0)) fail("convergence", "lr ", lr, " must be > 0");
  if (eval_every < 1) fail("convergence", "eval_every ", eval_every, " must be >= 1");
  if (eval_batch < 1) fail("convergence", "eval_batch ", eval_batch, " must be >= 1");
}

namespace {

// The task: teacher, student, optimizer and the input stream, all from the seed.
struct Task {
  ConvergenceOptions o;
  Rng data_rng;
  std::unique_ptr<nn::EventBranch> teacher, student;
  std::unique_ptr<AdamW> opt;

  Task(const ConvergenceOptions& opt_, Precision p) : o(opt_), data_rng(opt_.seed * 3 + 2) {
    o.check();
    Rng init_t(o.seed * 3 + 1), init_s(o.seed * 3);
    teacher = std::make_unique<nn::EventBranch>(nn::EventBranchOptions{}, init_t);
    {  // BN statistics of the teacher from its own inputs, so its outputs are scaled and input-dependent
      ag::NoGradGuard ng;
      teacher->train();
      Rng cal(o.seed * 3 + 7);
      for (int i = 0; i < 20; ++i) teacher->forward_all(ag::Var(random_input(o.batch, cal)));
    }
    teacher->eval();
    student = std::make_unique<nn::EventBranch>(nn::EventBranchOptions{}, init_s);
    student->set_precision(p);
    AdamOptions ao;
    ao.lr = o.lr;
    ao.weight_decay = 1e-4;
    opt = std::make_unique<AdamW>(student->trainable_parameters(), ao);
  }

  Tensor next_input() { return random_input(o.batch, data_rng); }

  Tensor random_input(int64_t B, Rng& rng) const {  // 16 bins with values at event pixels, channel 16 the mask
    const int64_t H = o.height, W = o.width;
    Tensor x({B, 17, H, W});
    for (int64_t n = 0; n < B; ++n)
      for (int64_t i = 0; i < H * W; ++i) {
        if (rng.uniform() >= o.event_density) continue;
        for (int64_t c = 0; c < 16; ++c) x[(n * 17 + c) * H * W + i] = static_cast<float>(rng.normal());
        x[(n * 17 + 16) * H * W + i] = 1.f;
      }
    return x;
  }

  // Loss of the student on x against the teacher (teacher in fp32, no tape).
  ag::Var loss(const Tensor& x) {
    Tensor soft, desc;
    {
      ag::NoGradGuard ng;
      nn::EventBranchOutput t = teacher->forward_all(ag::Var(x));
      soft = ag::softmax_channels(ag::scale(t.logits, 4.f)).value();
      desc = ag::l2_normalize_channels(t.descriptors).value();
    }
    const double cells = static_cast<double>(x.dim(0) * (o.height / 8) * (o.width / 8));
    // KL(teacher || student) = sum p (log p - log q): the entropy term is a constant of the batch.
    double entropy = 0;
    for (int64_t i = 0; i < soft.numel(); ++i)
      if (soft[i] > 0) entropy -= soft[i] * std::log(static_cast<double>(soft[i]));
    nn::EventBranchOutput s = student->forward_all(ag::Var(x));
    ag::Var ce = ag::scale(ag::masked_sum(ag::log_softmax_channels(s.logits), soft), static_cast<float>(-1.0 / cells));
    ag::Var kl = ag::add_scalar(ce, static_cast<float>(-entropy / cells));
    ag::Var cos = ag::masked_sum(ag::l2_normalize_channels(s.descriptors), desc);
    return ag::add(kl, ag::add_scalar(ag::scale(cos, static_cast<float>(-1.0 / cells)), 1.f));
  }
};

}  // namespace

ConvergenceRun run_distillation(const ConvergenceOptions& o, Precision p,
                                const std::function<void(int, double)>& on_step) {
  Task t(o, effective_precision(p));
  Rng held_out(o.seed * 3 + 11);
  const Tensor eval_x = t.random_input(o.eval_batch, held_out);
  ConvergenceRun run;
  for (int step = 0; step < t.o.steps; ++step) {
    t.student->train();
    ag::Var l = t.loss(t.next_input());
    run.train_loss.push_back(l.value()[0]);
    t.opt->zero_grad();
    l.backward();
    t.opt->step();
    if ((step + 1) % o.eval_every == 0 || step + 1 == o.steps) {
      ag::NoGradGuard ng;
      t.student->eval();
      run.eval_loss.push_back({step + 1, t.loss(eval_x).value()[0]});
    }
    if (on_step) on_step(step, run.train_loss.back());
  }
  return run;
}

std::vector<LayerGradientError> gradient_error_at_init(const ConvergenceOptions& o) {
  Task a(o, Precision::kFp32), b(o, effective_precision(Precision::kBf16));
  const Tensor x = a.next_input();
  for (Task* t : {&a, &b}) {
    t->student->train();
    t->student->zero_grad();
    t->loss(x).backward();
  }
  auto pa = a.student->named_parameters(), pb = b.student->named_parameters();
  std::vector<LayerGradientError> out;
  for (size_t i = 0; i < pa.size(); ++i) {
    const Tensor& ga = pa[i].second->var.grad();
    const Tensor& gb = pb[i].second->var.grad();
    if (!ga.defined() || !gb.defined()) continue;
    double d = 0, na = 0, nb = 0, ab = 0;
    for (int64_t k = 0; k < ga.numel(); ++k) {
      const double u = ga[k], v = gb[k];
      d += (v - u) * (v - u);
      na += u * u;
      nb += v * v;
      ab += u * v;
    }
    out.push_back({pa[i].first, ga.numel(), na > 0 ? std::sqrt(d / na) : 0.0,
                   na > 0 && nb > 0 ? ab / std::sqrt(na * nb) : 1.0});
  }
  return out;
}

}  // namespace evn::train
