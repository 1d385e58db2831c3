// `retrace bench`: benchmark programs that measure Retrace against peers run in the same process.
// The parent command is made by add_bench_command (tools/retrace/commands.h); each subcommand
// registers itself on it through one of these, in its own file.
#pragma once

#include <CLI/CLI.hpp>

namespace retrace::tools {

// `retrace bench database`: keyframe database search against FAISS (bench_database.cpp).
void add_bench_database_command(CLI::App& bench, int& exit_code);
// `retrace bench encode`: full encode latency of every engine and peer (bench_encode.cpp).
void add_bench_encode_command(CLI::App& bench, int& exit_code);

}  // namespace retrace::tools
