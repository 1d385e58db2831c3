#include "tools/retrace/commands.h"

namespace retrace::tools {
void add_replay_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand("replay", "Play a recording through the replay devices (not yet implemented)");
  cmd->callback([&exit_code] { exit_code = 1; });
}
}  // namespace retrace::tools
