// The program's data folder at run time (script_path.h).
#include <cstdlib>
#include <filesystem>
#include <string>

#include "tools/retrace/script_path.h"

namespace retrace::tools {
namespace {

namespace fs = std::filesystem;

enum class DataDir { kInstalled, kSourceTree, kNone };

struct Located {
  DataDir kind = DataDir::kNone;
  fs::path dir;
};

// Whether `path` is `dir` or below it (both made absolute, symlinks resolved where they exist).
bool is_under(const fs::path& path, const fs::path& dir) {
  std::error_code ec;
  const fs::path p = fs::weakly_canonical(path, ec);
  if (ec) return false;
  const fs::path d = fs::weakly_canonical(dir, ec);
  if (ec) return false;
  const fs::path rel = p.lexically_relative(d);
  return !rel.empty() && *rel.begin() != "..";
}

Located locate() {
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (ec) return {};
  // Installed: BINDIR/retrace next to DATADIR/retrace (RETRACE_DATA_FROM_BINDIR is "../share/retrace").
  const fs::path installed = (self.parent_path() / RETRACE_DATA_FROM_BINDIR).lexically_normal();
  if (fs::is_directory(installed, ec)) return {DataDir::kInstalled, installed};
  if (is_under(self, RETRACE_BINARY_DIR)) return {DataDir::kSourceTree, fs::path(RETRACE_SOURCE_DIR)};
  return {};
}

const Located& located() {
  static const Located where = locate();
  return where;
}

// `installed` below share/retrace, `source` below the source tree.
std::string data_path(const std::string& installed, const std::string& source, const std::string& name) {
  const Located& where = located();
  switch (where.kind) {
    case DataDir::kInstalled:
      return (where.dir / installed / name).string();
    case DataDir::kSourceTree:
      return (where.dir / source / name).string();
    case DataDir::kNone:
      break;
  }
  // Neither: the name under the installed layout of the configured prefix, for the message that it
  // is missing.
  return (fs::path(RETRACE_INSTALL_DATADIR) / installed / name).string();
}

}  // namespace

std::string script_path(const std::string& name) {
  if (const char* dir = std::getenv("RETRACE_SCRIPTS_DIR")) return std::string(dir) + "/" + name;
  return data_path("plots", "tools/plots", name);
}

std::string config_path(const std::string& name) { return data_path("config", "config", name); }

}  // namespace retrace::tools
