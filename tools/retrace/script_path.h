// Where the program's data is at run time, so an installed `retrace` needs no source tree:
//   installed: PREFIX/share/retrace/{plots,config,models}, found from the executable
//              (/proc/self/exe: PREFIX/bin/retrace);
//   built:     the source tree it was built from (tools/plots, config), but only for a binary
//              inside its build folder (tests, build/*/tools/retrace/retrace).
// Neither (a binary copied elsewhere without its data): the configured prefix's share/retrace path,
// so the error names the file that is missing.
// install_paths.cpp; retrace_paths links it.
#pragma once

#include <cstdlib>
#include <string>

namespace retrace::tools {

// A plotting script of tools/plots/: RETRACE_SCRIPTS_DIR/NAME if that is set, else as above.
std::string script_path(const std::string& name);

// A config file of config/ (NAME is e.g. "replay.toml"), as above.
std::string config_path(const std::string& name);

// The Python that has Debian's python3-matplotlib: /usr/bin/python3 (a `python3` earlier on PATH,
// e.g. from pyenv, does not see Debian's packages). RETRACE_PYTHON overrides.
inline std::string plot_python() {
  if (const char* python = std::getenv("RETRACE_PYTHON")) return python;
  return "/usr/bin/python3";
}

}  // namespace retrace::tools
