#pragma once
// `evnexus eval`: relative-pose AUC of event-to-image matching over a task list.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_eval_command(CLI::App& app, int& rc);
// `evnexus eval-curves`: several evaluations' pose-error curves on one PNG.
void add_eval_curves_command(CLI::App& app, int& rc);
}  // namespace evn::tools
