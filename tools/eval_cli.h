#pragma once
// `evnexus eval`: relative-pose AUC of event-to-image matching over a task list.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_eval_command(CLI::App& app, int& rc);
}  // namespace evn::tools
