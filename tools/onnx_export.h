#pragma once
// ONNX export of either network (opset 13, Debian libonnx-dev + protobuf): Conv / Relu /
// BatchNormalization / MaxPool nodes with the weights as initializers, input "input"
// [1, C, H, W] with symbolic H and W (multiples of 8), outputs "features", "logits" (65 x H/8 x
// W/8) and "descriptors" (raw, 256 x H/8 x W/8): the same tensors as our forward_all, so any ONNX
// runtime reproduces them; padding and keypoint post-processing stay outside the graph.
#include <string>

#include "nn/event_branch.h"
#include "nn/superpoint.h"

namespace evn::tools {
void export_onnx(nn::EventBranch& net, const std::string& path);
void export_onnx(nn::SuperPoint& net, const std::string& path);
}  // namespace evn::tools
