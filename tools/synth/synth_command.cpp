#include "tools/retrace/commands.h"

namespace retrace::tools {
void add_synth_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand("synth", "Render a synthetic forest run as a recording (not yet implemented)");
  cmd->callback([&exit_code] { exit_code = 1; });
}
}  // namespace retrace::tools
