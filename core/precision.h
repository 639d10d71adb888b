#pragma once
// Arithmetic precision of the convolution GEMMs (forward, grad-input, grad-weight):
//   fp32  exact fp32 path (the default, tested as before);
//   bf16  operands (activations, weights, gradients) rounded to bfloat16 inside the packing,
//         products accumulated in fp32 on the AVX512_BF16 kernel (core/gemm_packed_bf16.h).
// Master weights, optimizer state, BatchNorm, softmax, losses and reductions stay fp32 either way.
#include <string>

namespace evn {

enum class Precision { kFp32, kBf16 };

// "fp32" | "bf16"; anything else throws naming `what` (the flag or config key) and the value.
Precision parse_precision(const std::string& s, const char* what = "precision");
const char* precision_name(Precision p);

// What actually runs: kBf16 only where the AVX512_BF16 kernel is compiled in; otherwise kFp32, and
// a one-line notice on stderr the first time it happens in the process.
Precision effective_precision(Precision requested);

}  // namespace evn
