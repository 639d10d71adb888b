#pragma once
// `evnexus simulate`: write a simulated dataset (DAVIS-like or TUM-VIE-like rig) and its task list.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_simulate_command(CLI::App& app, int& rc);
// `evnexus photos`: the photo registry, with each entry's file on this machine.
void add_photos_command(CLI::App& app, int& rc);
}  // namespace evn::tools
