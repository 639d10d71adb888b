#pragma once
// `evnexus events info|convert|voxel|render`: the event-file commands.
#include <CLI/CLI.hpp>

namespace evn::tools {
// Registers the subcommands; each sets rc when it runs.
void add_events_commands(CLI::App& app, int& rc);
}  // namespace evn::tools
