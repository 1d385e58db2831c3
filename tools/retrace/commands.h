// Each subcommand of the `retrace` program registers itself on the CLI11 app through one of these.
#pragma once

#include <CLI/CLI.hpp>

namespace retrace::tools {

// Each returns the process exit status through the callback it installs: 0 success, 1 failure
// (the message is printed), 2 usage error (CLI11 prints it).
void add_synth_command(CLI::App& app, int& exit_code);
void add_replay_command(CLI::App& app, int& exit_code);
void add_mine_command(CLI::App& app, int& exit_code);
void add_train_command(CLI::App& app, int& exit_code);
void add_eval_command(CLI::App& app, int& exit_code);
void add_quantize_command(CLI::App& app, int& exit_code);  // tools/quantize/quantize_command.cpp
void add_report_command(CLI::App& app, int& exit_code);  // tools/eval/report_command.cpp
void add_bench_command(CLI::App& app, int& exit_code);  // tools/bench/bench_command.cpp
void add_model_command(CLI::App& app, int& exit_code);  // model_command.cpp (ONNX export / import)

}  // namespace retrace::tools
