#pragma once
// `evnexus extract` and `evnexus match`: features from either network, MNN matches and plots.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_model_commands(CLI::App& app, int& rc);
}  // namespace evn::tools
