// Module names and counts, save/load, BatchNorm modes, the event-branch stack.
#include <gtest/gtest.h>

#include <filesystem>

#include "autograd/ops.h"
#include "nn/event_branch.h"
#include "tests/common/test_util.h"

namespace evn::nn {
namespace {

TEST(EventBranch, ParameterCountsMatchTheSpec) {
  Rng rng(0);
  EventBranch plain(EventBranchOptions{}, rng);
  EXPECT_EQ(plain.parameter_count(), 1313283);  // METHOD.md A2, 17 input channels
  EventBranchOptions o;
  o.latent_adapter = true;
  EventBranch adapted(o, rng);
  EXPECT_EQ(adapted.parameter_count(), 1477891);  // the paper's 1.48M
  o.in_channels = 16;
  o.latent_adapter = false;
  EXPECT_EQ(EventBranch(o, rng).parameter_count(), 1312707);  // EI-Nexus public layout
}

TEST(EventBranch, StateDictNamesFollowPyTorch) {
  Rng rng(0);
  EventBranch m(EventBranchOptions{}, rng);
  SafeTensors st;
  m.state_dict(st);
  for (const char* k : {"backbone.l1.0.0.weight", "backbone.l1.0.0.bias", "backbone.l1.0.2.weight",
                        "backbone.l1.0.2.running_mean", "backbone.l1.0.2.running_var",
                        "backbone.l1.0.2.num_batches_tracked", "backbone.l4.1.0.weight",
                        "detector_head._detH1.0.weight", "detector_head._detH2.0.weight",
                        "detector_head._detH2.1.running_var", "descriptor_head._desH2.1.bias"})
    EXPECT_TRUE(st.has(k)) << k;
  EXPECT_EQ(st.entry("backbone.l1.0.0.weight").shape, (Shape{64, 17, 3, 3}));
  EXPECT_EQ(st.entry("detector_head._detH2.0.weight").shape, (Shape{65, 256, 1, 1}));
  EXPECT_EQ(st.names().size(), 12u * 2 + 12u * 5);  // 12 convs (w, b), 12 BNs (w, b, rm, rv, nbt)
}

TEST(EventBranch, ForwardShapesAndInputChecks) {
  Rng rng(1);
  EventBranch m(EventBranchOptions{}, rng);
  ag::Var x(test::random_tensor<float>({2, 17, 16, 24}, rng));
  EventBranchOutput o = m.forward_all(x);
  EXPECT_EQ(o.logits.shape(), (Shape{2, 65, 2, 3}));
  EXPECT_EQ(o.descriptors.shape(), (Shape{2, 256, 2, 3}));
  EXPECT_EQ(o.features.shape(), (Shape{2, 128, 2, 3}));
  EXPECT_THROW(m.forward_all(ag::Var(Tensor({1, 16, 16, 16}))), Error);
  EXPECT_THROW(m.forward_all(ag::Var(Tensor({1, 17, 12, 16}))), Error);
  // FLOPs as in PERF.md (12.4 GFLOP forward, 35.8 training at 256x256; PERF rounds, within 1%).
  EXPECT_NEAR(m.forward_flops(1, 256, 256) / 1e9, 12.4, 0.124);
  EXPECT_NEAR(m.train_flops(1, 256, 256) / 1e9, 35.8, 0.358);
}

TEST(Module, SaveLoadRoundTripAndErrors) {
  Rng rng(2);
  EventBranch a(EventBranchOptions{}, rng), b(EventBranchOptions{}, rng);
  a.train();
  a.forward_all(ag::Var(test::random_tensor<float>({2, 17, 8, 8}, rng)));  // moves running stats
  const std::string path = (std::filesystem::temp_directory_path() / "evn_nn_test.safetensors").string();
  a.save(path, {{"note", "test"}});
  b.load(path);
  auto pa = a.named_parameters(), pb = b.named_parameters();
  for (size_t i = 0; i < pa.size(); ++i) EXPECT_TRUE(test::all_close(pa[i].second->var.value(), pb[i].second->var.value(), 0, 0));
  auto ba = a.named_buffers(), bb = b.named_buffers();
  for (size_t i = 0; i < ba.size(); ++i) EXPECT_TRUE(test::all_close(*ba[i].second, *bb[i].second, 0, 0)) << ba[i].first;
  EXPECT_EQ((*b.named_int_buffers()[0].second)[0], 1);
  EventBranchOptions o;
  o.in_channels = 16;
  EventBranch c(o, rng);
  try {
    c.load(path);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'backbone.l1.0.0.weight' has shape [64,17,3,3], the module expects [64,16,3,3]"),
              std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos);
  }
  std::filesystem::remove(path);
}

TEST(BatchNorm2d, TrainUpdatesRunningStatsEvalUsesThem) {
  BatchNorm2d bn(2);
  Tensor x({4, 2, 1, 1});
  for (int64_t n = 0; n < 4; ++n) {
    x[n * 2] = static_cast<float>(n);          // channel 0: 0,1,2,3 -> mean 1.5, unbiased var 5/3
    x[n * 2 + 1] = 10.f;
  }
  bn.train();
  ag::Var y = bn.forward(ag::Var(x));
  EXPECT_NEAR(bn.running_mean()[0], 0.15, 1e-6);
  EXPECT_NEAR(bn.running_var()[0], 0.9 + 0.1 * 5.0 / 3.0, 1e-6);
  EXPECT_NEAR(y.value()[0], -1.5 / std::sqrt(1.25 + 1e-5), 1e-5);
  bn.eval();
  ag::Var z = bn.forward(ag::Var(x));
  EXPECT_NEAR(z.value()[2], (1 - 0.15) / std::sqrt(bn.running_var()[0] + 1e-5), 1e-5);
  EXPECT_NEAR(bn.running_mean()[0], 0.15, 1e-6);  // unchanged in eval
}

TEST(Conv2d, DefaultInitIsPyTorchsUniformBound) {
  Rng rng(3);
  Conv2d c(Conv2dOptions{17, 64, 3, 1, 1, true}, rng);
  const double bound = 1.0 / std::sqrt(17.0 * 9);
  double mx = 0;
  for (int64_t i = 0; i < c.weight().value().numel(); ++i) mx = std::max(mx, std::abs(double(c.weight().value()[i])));
  EXPECT_LE(mx, bound);
  EXPECT_GT(mx, 0.95 * bound);
  EXPECT_THROW(Conv2d(Conv2dOptions{0, 4, 3, 1, 1, true}, rng), Error);
}

}  // namespace
}  // namespace evn::nn
