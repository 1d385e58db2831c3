// Where the plotting scripts of tools/plots/ are: RETRACE_SCRIPTS_DIR if set (an installed tree),
// else the source tree this binary was built from.
#pragma once

#include <cstdlib>
#include <string>

namespace retrace::tools {

inline std::string script_path(const std::string& name) {
  if (const char* dir = std::getenv("RETRACE_SCRIPTS_DIR")) return std::string(dir) + "/" + name;
  return std::string(RETRACE_SOURCE_DIR) + "/tools/plots/" + name;
}

// The Python that has Debian's python3-matplotlib: /usr/bin/python3 (a `python3` earlier on PATH,
// e.g. from pyenv, does not see Debian's packages). RETRACE_PYTHON overrides.
inline std::string plot_python() {
  if (const char* python = std::getenv("RETRACE_PYTHON")) return python;
  return "/usr/bin/python3";
}

}  // namespace retrace::tools
