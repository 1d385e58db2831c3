// ServiceNotifier: tells the service manager how a long-running command is doing (systemd's
// Type=notify protocol through libsystemd's sd_notify): READY=1 once it serves, WATCHDOG=1 while
// it makes progress (systemd restarts it when these stop for WatchdogSec), STATUS= for
// `systemctl status`, STOPPING=1 when it shuts down. Outside systemd (no NOTIFY_SOCKET), or in a
// build without libsystemd (RETRACE_WITH_SYSTEMD=OFF), every call does nothing.
//
// Thread-safety: every member may be called from any thread (sd_notify opens its own socket).
#pragma once

#include <string_view>

#include "platform/clock.h"

namespace retrace::platform {

class ServiceNotifier {
 public:
  // Reads NOTIFY_SOCKET and WATCHDOG_USEC / WATCHDOG_PID from the environment.
  ServiceNotifier();

  // Whether a service manager listens (and this build can talk to it).
  bool active() const { return active_; }
  // How often systemd expects WATCHDOG=1 (its WatchdogSec); 0 when the watchdog is off.
  TimeNs watchdog_period_ns() const { return watchdog_ns_; }

  void ready() const;
  void watchdog() const;
  void status(std::string_view text) const;
  void stopping() const;

  // False when built without libsystemd.
  static bool compiled_in();

 private:
  void send(std::string_view message) const;
  bool active_ = false;
  TimeNs watchdog_ns_ = 0;
};

}  // namespace retrace::platform
