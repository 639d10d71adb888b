#pragma once
// `evnexus bench convergence`: fp32 against bf16 training on the fixed synthetic distillation task
// (train/convergence.h): both loss curves on one PNG, final losses, per-layer gradient error.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_convergence_bench(CLI::App* bench, int& rc);
}  // namespace evn::tools
