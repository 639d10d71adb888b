#pragma once
// `evnexus eval-homography`: our SuperPoint against OpenCV's ORB and SIFT on held-out photographs
// under known homographies (train/homography_eval.h).
#include <CLI/CLI.hpp>

namespace evn::tools {
void add_eval_homography_command(CLI::App& app, int& rc);
}  // namespace evn::tools
