// The `retrace bench` parent command: it only groups the benchmark subcommands.
#include "tools/bench/bench_command.h"

#include "tools/retrace/commands.h"

namespace retrace::tools {

void add_bench_command(CLI::App& app, int& exit_code) {
  auto* bench = app.add_subcommand("bench", "Benchmarks against peers run in the same process");
  bench->require_subcommand(1);
  add_bench_encode_command(*bench, exit_code);
  add_bench_database_command(*bench, exit_code);
}

}  // namespace retrace::tools
