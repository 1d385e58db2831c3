#include "platform/service_notify.h"

#include <cstdlib>
#include <string>

#ifdef RETRACE_SYSTEMD_ENABLED
#include <systemd/sd-daemon.h>
#endif

namespace retrace::platform {

ServiceNotifier::ServiceNotifier() {
#ifdef RETRACE_SYSTEMD_ENABLED
  const char* socket = std::getenv("NOTIFY_SOCKET");
  active_ = socket != nullptr && *socket != '\0';
  std::uint64_t usec = 0;
  // 0 = leave the variables in place: a restart of the command by its parent finds them again.
  if (active_ && sd_watchdog_enabled(0, &usec) > 0) watchdog_ns_ = static_cast<TimeNs>(usec) * 1000;
#endif
}

bool ServiceNotifier::compiled_in() {
#ifdef RETRACE_SYSTEMD_ENABLED
  return true;
#else
  return false;
#endif
}

void ServiceNotifier::send(std::string_view message) const {
#ifdef RETRACE_SYSTEMD_ENABLED
  if (active_) sd_notify(0, std::string(message).c_str());
#else
  (void)message;
#endif
}

void ServiceNotifier::ready() const { send("READY=1"); }
void ServiceNotifier::watchdog() const { send("WATCHDOG=1"); }
void ServiceNotifier::status(std::string_view text) const { send("STATUS=" + std::string(text)); }
void ServiceNotifier::stopping() const { send("STOPPING=1"); }

}  // namespace retrace::platform
