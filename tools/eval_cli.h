#pragma once
// `evnexus eval`: relative-pose AUC of event-to-image matching over a task list.
#include <CLI/CLI.hpp>
#include <string>
#include <utility>
#include <vector>

namespace evn::tools {
void add_eval_command(CLI::App& app, int& rc);
// `evnexus eval-curves`: several evaluations' pose-error curves on one PNG.
void add_eval_curves_command(CLI::App& app, int& rc);
// The pose-error curves of evaluations, (label, results.csv of `evnexus eval`) each, on one PNG in
// that order, the legend giving each AUC@20 (EI-Nexus convention); print_table: their AUCs on stdout.
void write_pose_error_curves(const std::string& png, const std::vector<std::pair<std::string, std::string>>& results,
                             bool print_table = false);
}  // namespace evn::tools
