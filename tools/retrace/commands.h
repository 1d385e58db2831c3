// Each subcommand of the `retrace` program registers itself on the CLI11 app through one of these.
#pragma once

#include <CLI/CLI.hpp>

namespace retrace::tools {

// Each returns the process exit status through the callback it installs: 0 success, 1 failure
// (the message is printed), 2 usage error (CLI11 prints it). The vehicle build (RETRACE_TOOLS=OFF)
// has replay, record, run and model only; the others are the tools build's (main.cpp).
void add_synth_command(CLI::App& app, int& exit_code);
void add_replay_command(CLI::App& app, int& exit_code);
// `retrace bench pipeline`, registered on the `bench` command (replay_command.cpp: it is a replay).
void add_bench_pipeline_command(CLI::App& bench, int& exit_code);
void add_record_command(CLI::App& app, int& exit_code);  // record_command.cpp
void add_run_command(CLI::App& app, int& exit_code);     // run_command.cpp
void add_mine_command(CLI::App& app, int& exit_code);
void add_train_command(CLI::App& app, int& exit_code);
void add_eval_command(CLI::App& app, int& exit_code);
void add_quantize_command(CLI::App& app, int& exit_code);  // tools/quantize/quantize_command.cpp
void add_report_command(CLI::App& app, int& exit_code);  // tools/eval/report_command.cpp
void add_bench_command(CLI::App& app, int& exit_code);  // tools/bench/bench_command.cpp
void add_model_command(CLI::App& app, int& exit_code);  // model_command.cpp (ONNX export / import)

}  // namespace retrace::tools
