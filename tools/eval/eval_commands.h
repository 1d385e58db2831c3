// The subcommands of `retrace eval` beyond `place` (eval_command.cpp), each in its own file; they
// register on the `eval` subcommand.
#pragma once

#include <CLI/CLI.hpp>

namespace retrace::tools {

void add_eval_pose_command(CLI::App& eval, int& exit_code);   // pose_command.cpp
void add_eval_loop_command(CLI::App& eval, int& exit_code);   // loop_command.cpp
void add_eval_drift_command(CLI::App& eval, int& exit_code);  // drift_command.cpp

}  // namespace retrace::tools
