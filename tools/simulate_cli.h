#pragma once
// `evnexus simulate`: write a simulated dataset (DAVIS-like or TUM-VIE-like rig) and its task list.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_simulate_command(CLI::App& app, int& rc);
}  // namespace evn::tools
