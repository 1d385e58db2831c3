// Logging through spdlog with one named logger per module ("synth", "replay", "camera.v4l2", ...),
// so a user can tell where a line came from and raise one module's level alone.
#pragma once

#include <memory>
#include <string>

#include <spdlog/spdlog.h>

namespace retrace::platform {

// The logger for a module, created on first use. Thread-safe (spdlog's registry is locked).
std::shared_ptr<spdlog::logger> logger(const std::string& module);

// Sets the level of every logger, present and future: "trace", "debug", "info", "warn", "error", "off".
void set_log_level(const std::string& level);

}  // namespace retrace::platform
