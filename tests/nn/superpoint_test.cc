// SuperPoint: the MagicLeap layout and key names, and PyTorch checkpoints (.pth zip and legacy)
// written by Debian's python3-torch, read by our restricted unpickler and run to PyTorch's outputs.
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "core/npy.h"
#include "core/pth.h"
#include "autograd/ops.h"
#include "nn/keypoints.h"
#include "nn/superpoint.h"

using namespace evn;
namespace fs = std::filesystem;

namespace {

// Runs the generator once per test binary; empty when python3-torch is missing.
struct RemoveAtExit {
  std::string dir;
  ~RemoveAtExit() {
    std::error_code ec;
    if (!dir.empty()) fs::remove_all(dir, ec);
  }
};

const std::string& torch_dir() {
  static RemoveAtExit cleanup;
  static const std::string d = [] {
    const fs::path p = fs::temp_directory_path() / ("evn_pth_" + std::to_string(::getpid()));
    fs::create_directories(p);
    const std::string cmd = "/usr/bin/python3 " EVN_SOURCE_DIR "/tests/nn/make_superpoint_pth.py " + p.string() +
                            " 3 > " + p.string() + "/log.txt 2>&1";
    cleanup.dir = p.string();
    return std::system(cmd.c_str()) == 0 ? p.string() : std::string();
  }();
  return d;
}

#define NEED_TORCH()                                                                              \
  if (torch_dir().empty()) {                                                                       \
    GTEST_SKIP() << "python3-torch not available (scripts/setup.sh installs it): no .pth to read"; \
  }

Tensor npy_tensor(const std::string& path) {
  const NpyArray a = npy_load(path);
  Tensor t(Shape(a.shape.begin(), a.shape.end()));
  std::memcpy(t.data(), a.data.data(), a.data.size());
  return t;
}

double max_rel_err(const Tensor& got, const Tensor& want) {
  double m = 0, scale = 0;
  for (int64_t i = 0; i < want.numel(); ++i) scale = std::max(scale, std::abs(static_cast<double>(want[i])));
  for (int64_t i = 0; i < want.numel(); ++i) m = std::max(m, std::abs(static_cast<double>(got[i]) - want[i]) / scale);
  return m;
}

}  // namespace

TEST(SuperPoint, MagicLeapLayoutAndKeys) {
  Rng rng(1);
  nn::SuperPoint sp(rng);
  EXPECT_EQ(sp.parameter_count(), nn::SuperPoint::kParameters);
  const char* names[] = {"conv1a", "conv1b", "conv2a", "conv2b", "conv3a", "conv3b",
                         "conv4a", "conv4b", "convPa", "convPb", "convDa", "convDb"};
  const auto params = sp.named_parameters();
  ASSERT_EQ(params.size(), 24u);
  for (size_t i = 0; i < 12; ++i) {
    EXPECT_EQ(params[2 * i].first, std::string(names[i]) + ".weight");
    EXPECT_EQ(params[2 * i + 1].first, std::string(names[i]) + ".bias");
  }
  EXPECT_THROW(sp.forward_all(ag::constant(Tensor({1, 1, 12, 16}))), Error);  // H not a multiple of 8
}

TEST(SuperPoint, LoadsPyTorchCheckpointsAndMatchesItsOutputs) {
  NEED_TORCH();
  const std::string d = torch_dir();
  std::map<std::string, std::string> ids;
  {
    std::ifstream f(d + "/blob_ids.txt");
    for (std::string n, id; f >> n >> id;) ids[n] = id;
  }
  const Tensor x = npy_tensor(d + "/input.npy");
  for (const char* file : {"sp_zip.pth", "sp_legacy.pth"}) {
    const PthFile pf = load_pth(d + "/" + file);
    EXPECT_EQ(pf.format, std::string(file) == "sp_zip.pth" ? "zip" : "legacy");
    EXPECT_EQ(pf.git_blob_id, ids[file]) << file;  // what `git hash-object` prints
    EXPECT_FALSE(pf.original_superpoint);
    ASSERT_EQ(pf.tensors.size(), 24u);
    Rng rng(7);
    nn::SuperPoint sp(rng);
    sp.load_pth(pf);
    ag::NoGradGuard ng;
    const nn::SuperPointOutput o = sp.forward_all(ag::constant(x));
    EXPECT_LT(max_rel_err(o.features.value(), npy_tensor(d + "/features.npy")), 1e-4) << file;
    EXPECT_LT(max_rel_err(o.logits.value(), npy_tensor(d + "/logits.npy")), 1e-4) << file;
    EXPECT_LT(max_rel_err(o.descriptors.value(), npy_tensor(d + "/descriptors.npy")), 1e-4) << file;
  }
}

// Keypoints, scores and descriptors of our post-processing equal LightGlue's (PyTorch) on the same
// weights and input: a 48x64 input needs no padding, so both see the same frame.
TEST(SuperPoint, KeypointsAndDescriptorsMatchLightGlue) {
  NEED_TORCH();
  const std::string d = torch_dir();
  Rng rng(7);
  nn::SuperPoint sp(rng);
  sp.load_pth(load_pth(d + "/sp_zip.pth"));
  const Tensor x = npy_tensor(d + "/input.npy");
  nn::KeypointOptions o;
  o.top_k = 200;
  const nn::Features f = nn::extract_superpoint(sp, x.reshape({48, 64}), o);
  const Tensor kp = npy_tensor(d + "/lg_keypoints.npy"), sc = npy_tensor(d + "/lg_scores.npy"),
               ds = npy_tensor(d + "/lg_descriptors.npy");
  ASSERT_EQ(f.kp.keypoints.shape(), kp.shape());
  const int64_t n = kp.shape()[0];
  ASSERT_GT(n, 20);
  for (int64_t i = 0; i < n; ++i) {
    EXPECT_EQ(f.kp.keypoints[2 * i], kp[2 * i]) << i;
    EXPECT_EQ(f.kp.keypoints[2 * i + 1], kp[2 * i + 1]) << i;
    EXPECT_NEAR(f.kp.scores[i], sc[i], 1e-4 * std::abs(sc[i]) + 1e-7) << i;
  }
  EXPECT_LT(max_rel_err(f.kp.descriptors, ds), 1e-4);
}

TEST(Pth, StridedHalfIntegerTensorsAndRefusedGlobals) {
  NEED_TORCH();
  const std::string d = torch_dir();
  for (const char* file : {"misc_zip.pth", "misc_legacy.pth"}) {
    const PthFile f = load_pth(d + "/" + file);
    const PthTensor* s = f.find("strided");  // arange(12).reshape(3, 4).t(): [4, 3], strides (1, 4)
    ASSERT_TRUE(s) << file;
    EXPECT_EQ(s->shape, (std::vector<int64_t>{4, 3}));
    const std::vector<float> want = {0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11};
    EXPECT_EQ(s->values, want) << file;
    EXPECT_EQ(f.find("half")->values, (std::vector<float>{-2, -1, 0, 1, 2})) << file;
    EXPECT_EQ(f.find("long")->ints, (std::vector<int64_t>{0, 1, 2})) << file;
    EXPECT_EQ(f.find("double")->values, (std::vector<float>{1.5f, -2.25f})) << file;
    EXPECT_EQ(f.find("offset")->values, (std::vector<float>{4, 5, 6})) << file;
  }
  fs::remove("/tmp/evn_pwned");
  try {
    load_pth(d + "/evil.pth");
    ADD_FAILURE() << "a pickle calling os.system was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("refusing global posix.system"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists("/tmp/evn_pwned"));
  // Wrong shapes and unknown keys are named.
  Rng rng(1);
  nn::SuperPoint sp(rng);
  try {
    sp.load_pth(load_pth(d + "/misc_zip.pth"));
    ADD_FAILURE() << "loaded a non-SuperPoint file";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("missing 'conv1a.weight'"), std::string::npos) << e.what();
  }
}

TEST(Pth, GitBlobIdAndBadFiles) {
  // `printf 'hello' | git hash-object --stdin` = b6fc4c620b67d95f953a5c1c1230aaab5db5a1b0
  const std::string h = "hello";
  EXPECT_EQ(git_blob_id(reinterpret_cast<const uint8_t*>(h.data()), h.size()), "b6fc4c620b67d95f953a5c1c1230aaab5db5a1b0");
  EXPECT_EQ(git_blob_id(nullptr, 0), "e69de29bb2d1d6434b8b29ae775ad8c2e48c5391");  // the empty blob
  const std::string junk = "not a checkpoint";
  EXPECT_THROW(parse_pth(reinterpret_cast<const uint8_t*>(junk.data()), junk.size(), "junk"), Error);
  const uint8_t trunc[] = {0x80, 0x02, 0x8a};
  EXPECT_THROW(parse_pth(trunc, sizeof trunc, "trunc"), Error);
}
