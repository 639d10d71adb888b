#pragma once
// The inference kernels' fused output stage (Winograd, direct bf16), as borrowed per-channel arrays:
//   y = scale[m] * act(acc + bias[m]) + shift[m]   (fma; act = ReLU or identity)
// Any pointer may be null: no bias, scale 1, shift 0.

namespace evn {

struct OutputStage {
  const float* bias = nullptr;   // [M] or null
  bool relu = false;
  const float* scale = nullptr;  // [M] or null (1)
  const float* shift = nullptr;  // [M] or null (0)
};

}  // namespace evn
