#pragma once
// `evnexus train STAGE --config C.json --run DIR`: the shared trainer (train/trainer.h) on one stage,
// with curves redrawn in the run directory as it goes.
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_train_command(CLI::App& app, int& rc);
// `evnexus homographic-adaptation --weights W --images DIR --out DIR`: pseudo ground truth.
void add_adaptation_command(CLI::App& app, int& rc);
}  // namespace evn::tools
