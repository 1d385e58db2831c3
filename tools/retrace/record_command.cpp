// `retrace record --config FILE --out DIR [--duration-s S] [--min-free-mb M] [--jpeg-quality Q]`:
// the configured cameras and CAN buses into a recording v1 folder (record.h), stopped by the
// duration, SIGINT/SIGTERM, or the free-disk guard, always leaving a valid recording.
#include <cstdio>

#include <fmt/format.h>

#include "platform/log.h"
#include "tools/retrace/commands.h"
#include "tools/retrace/record.h"
#include "tools/retrace/stop_signals.h"

namespace retrace::tools {
namespace {

int run_record(const RecordOptions& options) {
  std::atomic<bool> stop{false};
  // Before the devices start their threads, so they all inherit the blocked signals.
  StopSignals signals([&](int signal) {
    platform::logger("record")->info("signal {}: stopping, finishing the recording", signal);
    stop.store(true);
  });
  auto summary = record(options, stop);
  if (!summary) {
    fmt::print(stderr, "retrace record: {}\n", summary.message());
    return 1;
  }
  fmt::print("{}", format_summary(*summary, options.out));
  // A stop by the guard or a write failure is not what the user asked for: a non-zero status, with
  // the recording still valid.
  const bool wanted = summary->stop_reason == "stop requested" || summary->stop_reason == "duration reached" ||
                      summary->stop_reason == "every camera ended";
  return wanted ? 0 : 3;
}

}  // namespace

void add_record_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand("record", "Record the configured cameras and CAN buses into a recording folder");
  auto options = std::make_shared<RecordOptions>();
  cmd->add_option("--config", options->config, "Vehicle config with [cameras.*] and [can.*] (docs/hardware.md)")
      ->required();
  cmd->add_option("--out", options->out, "New recording folder")->required();
  cmd->add_option("--duration-s", options->duration_s, "Stop after this many seconds (0: until SIGINT/SIGTERM)")
      ->capture_default_str();
  cmd->add_option("--min-free-mb", options->min_free_mb, "Stop when the output's disk has less free space")
      ->capture_default_str();
  cmd->add_option("--jpeg-quality", options->jpeg_quality, "JPEG quality 0..100")->capture_default_str();
  cmd->callback([&exit_code, options] { exit_code = run_record(*options); });
}

}  // namespace retrace::tools
