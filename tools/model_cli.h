#pragma once
// `evnexus extract` and `evnexus match`: features from either network, MNN matches and plots.
#include <CLI/CLI.hpp>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>

#include "nn/event_branch.h"
#include "nn/superpoint.h"

namespace evn::tools {
void add_model_commands(CLI::App& app, int& rc);
void add_infer_bench(CLI::App* bench, int& rc);  // `evnexus bench infer`
// SuperPoint from a .pth (original or PyTorch-written) or our .safetensors; the event branch from
// our .safetensors (architecture read from the keys). Errors name the file. `provenance` gets what
// identifies the weights: the file, and its recipe_sha1 / architecture / evnexus_version
// (safetensors metadata) or git_blob_id and whether it is the original superpoint_v1.pth.
// An empty path means the shipped teacher, default_superpoint_weights().
std::unique_ptr<nn::SuperPoint> load_superpoint_weights(const std::string& path, nlohmann::json* provenance = nullptr);
// weights/NAME in the working directory, else in the source tree; "" when neither has it.
std::string shipped_weights(const std::string& name);
// weights/superpoint_evnexus.safetensors (in the working directory, else the source tree); throws
// saying how to get it or what to pass instead.
std::string default_superpoint_weights();
// The shipped stage-1 event branch, weights/event_pretrained.safetensors (eval's and distill's default).
std::string default_event_weights();
std::unique_ptr<nn::EventBranch> load_event_branch_weights(const std::string& path, nlohmann::json* provenance = nullptr);
// An 8-bit grey image as the networks' input: [H, W] = pixel / 255.
Tensor gray_tensor(const cv::Mat& grey);
}  // namespace evn::tools
