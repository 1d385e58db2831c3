// retrace: the one command-line program. Every subcommand has --help; `retrace --help` lists them.
#include <CLI/CLI.hpp>

#include "platform/log.h"
#include "tools/retrace/commands.h"

int main(int argc, char** argv) {
  CLI::App app{"Retrace: bi-directional visual loop closure for forestry machines"};
  app.require_subcommand(1);
  std::string log_level = "info";
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off")->capture_default_str();
  app.set_version_flag("--version", "retrace 0.1.0");
  app.parse_complete_callback([&] { retrace::platform::set_log_level(log_level); });

  // The vehicle build (RETRACE_TOOLS=0) has run, record, replay and model; the tools build adds the
  // rest, in this order so `retrace --help` lists them as before.
  int exit_code = 0;
#if RETRACE_TOOLS
  retrace::tools::add_synth_command(app, exit_code);
#endif
  retrace::tools::add_replay_command(app, exit_code);
  retrace::tools::add_record_command(app, exit_code);
  retrace::tools::add_run_command(app, exit_code);
#if RETRACE_TOOLS
  retrace::tools::add_mine_command(app, exit_code);
  retrace::tools::add_train_command(app, exit_code);
  retrace::tools::add_eval_command(app, exit_code);
  retrace::tools::add_quantize_command(app, exit_code);
  retrace::tools::add_report_command(app, exit_code);
  retrace::tools::add_bench_command(app, exit_code);
  retrace::tools::add_bench_pipeline_command(*app.get_subcommand("bench"), exit_code);
#endif
  retrace::tools::add_model_command(app, exit_code);

  CLI11_PARSE(app, argc, argv);
  return exit_code;
}
