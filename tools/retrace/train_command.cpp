// `retrace train place|pose|baseline ...` runs retrace-train, the libtorch training binary, so that
// this program (the one on the vehicle) never links libtorch. Arguments pass through unchanged.
#include <unistd.h>

#include <filesystem>
#include <vector>

#include <fmt/format.h>

#include "tools/retrace/commands.h"

namespace retrace::tools {
namespace {

std::string find_train_binary() {
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    for (const auto& candidate : {self.parent_path() / "retrace-train", self.parent_path() / "../train/retrace-train"}) {
      if (std::filesystem::exists(candidate)) return candidate.string();
    }
  }
  return "retrace-train";  // from PATH
}

}  // namespace

void add_train_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand("train",
                                 "Train networks (runs retrace-train): place, pose, baseline fc|fcnorm; "
                                 "`retrace train place --help` lists the options");
  cmd->prefix_command();
  cmd->set_help_flag();  // --help is passed through to retrace-train
  cmd->callback([cmd, &exit_code] {
    const std::string binary = find_train_binary();
    std::vector<std::string> args = {binary};
    for (const auto& a : cmd->remaining()) args.push_back(a);
    if (args.size() == 1) args.push_back("--help");
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    ::execvp(binary.c_str(), argv.data());
    fmt::print(stderr, "retrace train: cannot run {} (built only when libtorch is installed: "
               "apt-get install libtorch-dev, then rebuild)\n", binary);
    exit_code = 1;
  });
}

}  // namespace retrace::tools
