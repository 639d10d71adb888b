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
  // Winograd only: y is [M, H/2, W/2] (H, W even), each 2x2 output tile's max in the max-pool's
  // order, max(max(y00, y01), max(y10, y11)): a following 2x2 max-pool fused, the full-resolution
  // map never written.
  bool pool2 = false;
  // bf16 3x3 kernels only (direct and Winograd c16): [C] or null. The kernel convolves x - in_offset
  // per input channel, the zero border read as -in_offset (so still the true zero), and rounds that
  // to bf16 instead of x: the per-channel offset that activations ride on (a random network's bias,
  // a BatchNorm shift) costs no bf16 bits. bias must then carry conv(in_offset) over the whole 3x3
  // support (InferenceConv::set_input_offsets makes both).
  const float* in_offset = nullptr;
};

}  // namespace evn
