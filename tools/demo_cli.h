#pragma once
// `evnexus demo`: the main job end to end (issue 14). Simulates a small TUM-VIE-like target domain
// (or takes the user's recordings), evaluates the pseudo-image baseline, the shipped pretrained
// branch and the shipped adaptation on its held-out part, self-distils for as many steps as the time
// budget allows, evaluates the result, and prints the table. Each stage is an `evnexus` command run
// as a child process (printed as it starts, so a user can rerun any of them), skipped on a rerun
// when its output exists.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_demo_command(CLI::App& app, int& rc);
}  // namespace evn::tools
