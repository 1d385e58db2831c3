// `retrace mine RECORDING... --out DIR`: training-data selection (paper III-C).
#include <cstdlib>
#include <filesystem>

#include <fmt/format.h>

#include "platform/log.h"
#include "tools/mine/mining.h"
#include "tools/retrace/commands.h"
#include "tools/retrace/script_path.h"

namespace retrace::tools {

void add_mine_command(CLI::App& app, int& exit_code) {
  struct Args {
    std::vector<std::string> recordings;
    std::string out;
    std::string config;
    std::vector<double> backward_window;
    std::uint64_t seed = 1;
    bool plot = true;
  };
  auto args = std::make_shared<Args>();
  auto* cmd = app.add_subcommand("mine", "Mine training triplets and relative poses from recordings with ground truth");
  cmd->add_option("recordings", args->recordings, "Recording folders (with groundtruth.tum)")->required();
  cmd->add_option("--out", args->out, "Dataset folder to write")->required();
  cmd->add_option("--config", args->config, "TOML file with a [mine] table of options (see docs/mining.md)");
  cmd->add_option("--backward-window", args->backward_window, "Backward positive window MIN MAX in metres")
      ->expected(2);
  cmd->add_option("--seed", args->seed, "Seed for drawing negatives")->capture_default_str();
  cmd->add_flag("!--no-plot", args->plot, "Do not draw selection.png");
  cmd->callback([args, &exit_code, cmd] {
    auto log = platform::logger("mine");
    mine::MineOptions options;
    if (!args->config.empty()) {
      auto config = platform::Config::load_file(args->config);
      if (!config) {
        log->error("{}", config.message());
        exit_code = 1;
        return;
      }
      auto table = config->root().table("mine");
      platform::Status status = table ? mine::load_options(*table, options) : platform::Status(table.error());
      if (!status) {
        log->error("{}", status.message());
        exit_code = 1;
        return;
      }
    }
    if (cmd->count("--seed") > 0) options.seed = args->seed;
    if (args->backward_window.size() == 2) {
      options.backward_min_m = args->backward_window[0];
      options.backward_max_m = args->backward_window[1];
      if (options.backward_min_m < 0 || options.backward_max_m <= options.backward_min_m) {
        log->error("--backward-window: expected 0 <= MIN < MAX, got {} {}", options.backward_min_m,
                   options.backward_max_m);
        exit_code = 1;
        return;
      }
    }
    log->info("{}", mine::describe(options));

    std::string command_line = "retrace mine";
    for (const auto& r : args->recordings) command_line += " " + r;
    command_line += " --out " + args->out;
    const auto print = [](const drivers::recording::Recording& recording, const mine::Dataset& dataset) {
      int forward = 0;
      int backward = 0;
      for (const auto& p : dataset.pairs) (p.kind == mine::Case::kForward ? forward : backward)++;
      fmt::print("{}: {} queries, {} forward pairs, {} backward pairs, {} triplets\n", recording.directory(),
                 dataset.queries.size(), forward, backward, dataset.triplets.size());
      for (const auto& [reason, n] : dataset.rejected) fmt::print("  rejected {:6d}  {}\n", n, reason);
    };
    if (auto status = mine::mine_recordings(args->recordings, options, args->out, command_line, print); !status) {
      log->error("{}", status.message());
      exit_code = 1;
      return;
    }
    fmt::print("dataset written to {}\n", args->out);
    if (args->plot) {
      const std::string script = script_path("plot_selection.py");
      const std::string command =
          fmt::format("'{}' '{}' '{}/selection.json' '{}/selection.png'", plot_python(), script, args->out, args->out);
      if (std::system(command.c_str()) != 0) {
        log->warn("could not draw {}/selection.png (needs python3-matplotlib): {}", args->out, command);
      } else {
        fmt::print("sample-selection figure: {}/selection.png\n", args->out);
      }
    }
  });
}

}  // namespace retrace::tools
