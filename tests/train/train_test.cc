// Optimizers against hand-computed steps, schedules, clipping, EMA, and exact checkpoint resume.
#include <gtest/gtest.h>

#include "core/parallel.h"

#include <cmath>
#include <filesystem>

#include "autograd/ops.h"
#include "core/sha1.h"
#include "train/checkpoint.h"
#include "train/ema.h"
#include "train/optim.h"
#include "train/schedule.h"
#include "train/synthetic_step.h"
#include "tests/common/test_util.h"

namespace evn::train {
namespace {

Var param(std::vector<float> v) { return Var(Tensor::from({static_cast<int64_t>(v.size())}, v), true); }
void set_grad(Var& p, std::vector<float> g) { p.grad() = Tensor::from({static_cast<int64_t>(g.size())}, g); }

TEST(Adam, TwoStepsByHand) {
  // p = 1, g = 0.5 then -0.25; lr 0.1, betas (0.9, 0.999), eps 1e-8, no decay.
  Var p = param({1.f});
  AdamOptions o;
  o.lr = 0.1;
  Adam opt({p}, o);
  set_grad(p, {0.5f});
  opt.step();
  // step 1: m = 0.05, v = 0.00025, mhat = 0.5, vhat = 0.25 -> p = 1 - 0.1 * 0.5 / 0.5 = 0.9
  EXPECT_NEAR(p.value()[0], 0.9, 1e-6);
  set_grad(p, {-0.25f});
  opt.step();
  const double m = 0.9 * 0.05 + 0.1 * -0.25, v = 0.999 * 0.00025 + 0.001 * 0.0625;
  const double want = 0.9 - 0.1 * (m / (1 - 0.81)) / (std::sqrt(v / (1 - 0.999 * 0.999)) + 1e-8);
  EXPECT_NEAR(p.value()[0], want, 1e-6);
}

TEST(Adam, CoupledVersusDecoupledWeightDecay) {
  Var a = param({2.f}), b = param({2.f});
  AdamOptions o;
  o.lr = 0.01;
  o.weight_decay = 0.1;
  Adam adam({a}, o);
  AdamW adamw({b}, o);
  set_grad(a, {0.f});
  set_grad(b, {0.f});
  adam.step();
  adamw.step();
  // Adam: g = 0 + 0.1 * 2 = 0.2 -> first step moves by lr (sign of g): 2 - 0.01 = 1.99
  EXPECT_NEAR(a.value()[0], 1.99, 1e-6);
  // AdamW: p *= 1 - lr*wd -> 1.998, then zero gradient moves nothing
  EXPECT_NEAR(b.value()[0], 2.0 * (1 - 0.001), 1e-6);
}

TEST(Sgd, MomentumNesterovAndDecayByHand) {
  Var p = param({1.f}), q = param({1.f});
  SgdOptions o;
  o.lr = 0.1;
  o.momentum = 0.9;
  o.weight_decay = 0.01;
  Sgd sgd({p}, o);
  o.nesterov = true;
  Sgd nes({q}, o);
  for (float g : {1.f, 1.f}) {
    set_grad(p, {g});
    set_grad(q, {g});
    sgd.step();
    nes.step();
  }
  // step 1: g = 1.01, buf = 1.01, p = 0.899; step 2: g = 1 + 0.00899, buf = 0.9*1.01 + 1.00899
  const double g1 = 1.01, p1 = 1 - 0.1 * g1, g2 = 1 + 0.01 * p1, buf2 = 0.9 * g1 + g2;
  EXPECT_NEAR(p.value()[0], p1 - 0.1 * buf2, 1e-6);
  const double q1 = 1 - 0.1 * (g1 + 0.9 * g1), h2 = 1 + 0.01 * q1, nb2 = 0.9 * g1 + h2;
  EXPECT_NEAR(q.value()[0], q1 - 0.1 * (h2 + 0.9 * nb2), 1e-6);
  EXPECT_THROW(Sgd({p}, SgdOptions{0.1, 0.0, 0.0, 0.0, true}), Error);
}

TEST(Optimizer, SkipsParametersWithoutGradient) {
  Var p = param({1.f}), q = param({1.f});
  Adam opt({p, q}, AdamOptions{});
  set_grad(p, {1.f});
  opt.step();
  EXPECT_NE(p.value()[0], 1.f);
  EXPECT_EQ(q.value()[0], 1.f);
}

TEST(Schedule, CosineWithWarmup) {
  CosineSchedule s{1.0, 0.1, 110, 10};
  s.check();
  EXPECT_DOUBLE_EQ(s.lr(0), 0.1);
  EXPECT_DOUBLE_EQ(s.lr(9), 1.0);
  EXPECT_DOUBLE_EQ(s.lr(10), 1.0);
  EXPECT_NEAR(s.lr(60), 0.55, 1e-12);
  EXPECT_NEAR(s.lr(110), 0.1, 1e-12);
  EXPECT_NEAR(s.lr(500), 0.1, 1e-12);
  EXPECT_THROW((CosineSchedule{1.0, 2.0, 10, 0}).check(), Error);
}

TEST(Clip, GlobalNormClipping) {
  Var a = param({3.f}), b = param({0.f, 4.f});
  set_grad(a, {3.f});
  set_grad(b, {0.f, 4.f});
  const double n = clip_grad_norm({a, b}, 1.0);
  EXPECT_NEAR(n, 5.0, 1e-9);
  EXPECT_NEAR(a.grad()[0], 3.0 / (5 + 1e-6), 1e-7);
  EXPECT_NEAR(b.grad()[1], 4.0 / (5 + 1e-6), 1e-7);
  set_grad(a, {0.1f});
  clip_grad_norm({a}, 1.0);
  EXPECT_FLOAT_EQ(a.grad()[0], 0.1f);  // below the bound: untouched
}

TEST(Ema, WarmupThenMomentum) {
  Rng rng(1);
  nn::BatchNorm2d student(1), teacher(1);
  Ema ema(teacher, student, EmaOptions{0.9, 2});
  student.weight().value()[0] = 3.f;
  ema.update(1);  // before start_step: teacher keeps its initial weight
  EXPECT_FLOAT_EQ(teacher.weight().value()[0], 1.f);
  ema.update(2);
  EXPECT_NEAR(teacher.weight().value()[0], 0.9 * 1 + 0.1 * 3, 1e-6);
  ema.update(3);
  EXPECT_NEAR(teacher.weight().value()[0], 0.9 * 1.2 + 0.1 * 3, 1e-6);
}

// The BN running statistics follow the same average as the weights, not the student's values: a
// teacher with ~initial weights and the student's statistics loses its keypoints (the bug until
// 2026-12-24, which copied them).
TEST(Ema, AveragesRunningStatisticsLikeTheWeights) {
  nn::BatchNorm2d student(2), teacher(2);
  Ema ema(teacher, student, EmaOptions{0.99, 0});
  auto sb = student.named_buffers(), tb = teacher.named_buffers();
  ASSERT_EQ(sb.size(), 2u);  // running_mean, running_var
  for (auto& [name, t] : sb)
    for (int64_t i = 0; i < t->numel(); ++i) (*t)[i] = 5.f + static_cast<float>(i);
  std::vector<std::vector<float>> before;
  for (auto& [name, t] : tb) before.emplace_back(t->data(), t->data() + t->numel());
  ema.update(0);
  for (size_t k = 0; k < tb.size(); ++k)
    for (int64_t i = 0; i < tb[k].second->numel(); ++i)
      EXPECT_NEAR((*tb[k].second)[i], 0.99 * before[k][i] + 0.01 * (5.0 + i), 1e-6) << tb[k].first << "[" << i << "]";
}

// A tiny training loop: conv -> BN -> loss, AdamW with cosine lr, EMA, Rng-driven inputs.
struct Loop {
  Rng rng{5};
  Rng init{7};
  nn::Sequential model, teacher;
  std::unique_ptr<AdamW> opt;
  std::unique_ptr<Ema> ema;
  CosineSchedule sched{1e-2, 1e-4, 20, 2};
  long step = 0;
  Loop() {
    for (auto* m : {&model, &teacher}) {
      Rng r(7);
      m->add(std::make_shared<nn::Conv2d>(nn::Conv2dOptions{2, 3, 3, 1, 1, true}, r))
          .add(std::make_shared<nn::BatchNorm2d>(3));
    }
    opt = std::make_unique<AdamW>(model.trainable_parameters(), AdamOptions{});
    ema = std::make_unique<Ema>(teacher, model, EmaOptions{0.9, 3});
  }
  void run(int n) {
    for (int i = 0; i < n; ++i, ++step) {
      opt->set_lr(sched.lr(step));
      Tensor x = test::random_tensor<float>({2, 2, 5, 5}, rng);
      Var loss = ag::mean(ag::square(model.forward(Var(x))));
      opt->zero_grad();
      loss.backward();
      opt->step();
      ema->update(step + 1);
    }
  }
  TrainState state() { return TrainState{&model, opt.get(), &teacher, &rng, step}; }
};

TEST(Checkpoint, ResumeRepeatsTheUninterruptedRunBitForBit) {
  const std::string path = (std::filesystem::temp_directory_path() / "evn_ckpt_test.safetensors").string();
  Loop straight;
  straight.run(10);
  Loop first;
  first.run(6);
  const std::string recipe = R"({"lr":0.001,"steps":10})";
  save_checkpoint(path, first.state(), {{"recipe", recipe}});
  {
    const SafeTensors meta = SafeTensors::load(path);
    EXPECT_EQ(meta.metadata().at("recipe_sha1"), sha1_hex(recipe));
    EXPECT_EQ(meta.metadata().at("evnexus_version"), std::string(evnexus_version()));
    EXPECT_NE(std::string(evnexus_version()), "unknown");
  }
  Loop resumed;  // fresh objects, then everything restored from the file
  TrainState st = resumed.state();
  EXPECT_EQ(load_checkpoint(path, st), 6);
  resumed.step = st.step;
  resumed.run(4);
  auto a = straight.model.named_parameters(), b = resumed.model.named_parameters();
  for (size_t i = 0; i < a.size(); ++i)
    EXPECT_TRUE(test::all_close(a[i].second->var.value(), b[i].second->var.value(), 0, 0)) << a[i].first;
  auto ta = straight.teacher.named_parameters(), tb = resumed.teacher.named_parameters();
  for (size_t i = 0; i < ta.size(); ++i)
    EXPECT_TRUE(test::all_close(ta[i].second->var.value(), tb[i].second->var.value(), 0, 0)) << ta[i].first;
  auto ba = straight.model.named_buffers(), bb = resumed.model.named_buffers();
  for (size_t i = 0; i < ba.size(); ++i) EXPECT_TRUE(test::all_close(*ba[i].second, *bb[i].second, 0, 0));
  EXPECT_EQ(straight.rng.next_u64(), resumed.rng.next_u64());
  // A checkpoint of another model names the mismatching key and the file.
  Loop other;
  nn::Sequential wrong;
  Rng r(1);
  wrong.add(std::make_shared<nn::Conv2d>(nn::Conv2dOptions{2, 4, 3, 1, 1, true}, r));
  TrainState ws{&wrong, other.opt.get(), nullptr, &other.rng, 0};
  try {
    load_checkpoint(path, ws);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("model.0.weight"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
  std::filesystem::remove(path);
}

TEST(SyntheticStep, LossFallsAndRunsRepeatBitForBit) {
  for (Precision prec : {Precision::kFp32, Precision::kBf16}) {
    SyntheticStepOptions o;
    o.batch = 2;
    o.height = 16;
    o.width = 16;
    o.precision = prec;
    SyntheticStep a(o), b(o);
    std::vector<double> la, lb;
    for (int i = 0; i < 8; ++i) {
      la.push_back(a.step());
      lb.push_back(b.step());
    }
    EXPECT_EQ(la, lb) << precision_name(prec);
    EXPECT_LT(la.back(), 0.7 * la.front()) << precision_name(prec);
  }
}

TEST(SyntheticStep, Bf16TracksFp32AndIsThreadCountIndependent) {
  // The same seed in both precisions: the first loss differs only by bf16 rounding; a bf16 run at
  // 1 and at 2 threads repeats bit for bit (every reduction has a fixed order).
  auto losses = [](Precision p, int threads) {
    set_num_threads(threads);
    SyntheticStepOptions o;
    o.batch = 2, o.height = 24, o.width = 32, o.precision = p;
    SyntheticStep s(o);
    std::vector<double> l;
    for (int i = 0; i < 4; ++i) l.push_back(s.step());
    set_num_threads(0);
    return l;
  };
  const auto f = losses(Precision::kFp32, 2), b1 = losses(Precision::kBf16, 1), b2 = losses(Precision::kBf16, 2);
  EXPECT_EQ(b1, b2);
  EXPECT_NEAR(b2[0], f[0], 0.01 * std::abs(f[0]));
  if (effective_precision(Precision::kBf16) == Precision::kBf16) {
    EXPECT_NE(b2[0], f[0]);
  }
}

}  // namespace
}  // namespace evn::train
