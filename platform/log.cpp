#include "platform/log.h"

#include <mutex>

#include <spdlog/sinks/stdout_color_sinks.h>

namespace retrace::platform {

std::shared_ptr<spdlog::logger> logger(const std::string& module) {
  // Two threads asking for a new module at once must not both register it (spdlog would throw).
  static std::mutex creation;
  std::lock_guard lock(creation);
  if (auto existing = spdlog::get(module)) return existing;
  // Logs go to stderr: stdout belongs to command output (events, tables) that users pipe.
  auto created = spdlog::stderr_color_mt(module);
  created->set_pattern("[%H:%M:%S.%e] [%n] [%^%l%$] %v");
  return created;
}

void set_log_level(const std::string& level) {
  spdlog::set_level(spdlog::level::from_str(level));
}

}  // namespace retrace::platform
