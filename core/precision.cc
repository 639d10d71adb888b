#include "core/precision.h"

#include <atomic>
#include <cstdio>

#include "core/error.h"
#include "core/gemm_packed_bf16.h"

namespace evn {

Precision parse_precision(const std::string& s, const char* what) {
  if (s == "fp32") return Precision::kFp32;
  if (s == "bf16") return Precision::kBf16;
  fail("precision", what, " '", s, "' is not one of fp32, bf16");
}

const char* precision_name(Precision p) { return p == Precision::kBf16 ? "bf16" : "fp32"; }

Precision effective_precision(Precision requested) {
  if (requested == Precision::kFp32 || bf16_packed_available()) return requested;
  static std::atomic<bool> told{false};
  if (!told.exchange(true))
    std::fprintf(stderr, "evnexus: bf16 requested but this build has no AVX512_BF16 kernel (CPU or -march); running fp32\n");
  return Precision::kFp32;
}

}  // namespace evn
