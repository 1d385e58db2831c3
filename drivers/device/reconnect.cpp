// Reconnect options shared by the live drivers.
#include "drivers/device/reconnect.h"

#include "platform/log.h"

namespace retrace::drivers::device {

platform::Status load_backoff(const platform::ConfigTable& table, BackoffOptions& options) {
  double initial_ms = platform::ns_to_ms(options.initial_ns);
  double max_ms = platform::ns_to_ms(options.max_ns);
  if (auto s = table.get("reconnect_initial_ms", initial_ms); !s) return s;
  if (auto s = table.get("reconnect_max_ms", max_ms); !s) return s;
  if (initial_ms <= 0) {
    return platform::make_error("{}: key '{}': expected a positive time in milliseconds",
                                table.where("reconnect_initial_ms"), table.path("reconnect_initial_ms"));
  }
  if (max_ms < initial_ms) {
    return platform::make_error("{}: key '{}': expected at least reconnect_initial_ms ({} ms)",
                                table.where("reconnect_max_ms"), table.path("reconnect_max_ms"), initial_ms);
  }
  options.initial_ns = static_cast<platform::TimeNs>(initial_ms * 1e6);
  options.max_ns = static_cast<platform::TimeNs>(max_ms * 1e6);
  return {};
}

ReadResult report_lost(Backoff& backoff, std::uint64_t& disconnects, const std::string& logger,
                       std::string message) {
  ++disconnects;
  backoff.lost(platform::now_ns());
  message += "; reconnecting";
  platform::logger(logger)->warn("{}", message);
  return {ReadStatus::kError, std::move(message)};
}

void report_opened(bool& ever_opened, std::uint64_t& reconnects, const std::string& logger,
                   const std::string& name) {
  if (ever_opened) {
    ++reconnects;
    platform::logger(logger)->info("{}: reconnected", name);
  }
  ever_opened = true;
}

}  // namespace retrace::drivers::device
