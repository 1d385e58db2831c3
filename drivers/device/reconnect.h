// What every live device driver (cameras, CAN adapters) needs when the device goes away: an
// exponential reconnect backoff, and the mapping of a device clock onto the pipeline clock.
//
// Thread-safety: none; each belongs to one driver, used from that driver's read() thread.
#pragma once

#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>

#include <fmt/format.h>

#include "drivers/can/can_bus.h"  // ReadResult
#include "platform/clock.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::device {

struct BackoffOptions {
  // First delay after a failure; doubles after every failed attempt up to max_ns. A device that
  // comes back is usually back within a second (USB re-enumeration, a bus restart), one that does
  // not should not be hammered.
  platform::TimeNs initial_ns = 100 * platform::kNsPerMs;
  platform::TimeNs max_ns = 5 * platform::kNsPerSecond;
};

// Reads reconnect_initial_ms and reconnect_max_ms of a driver's table (the driver lists them in its
// own reject_unknown()).
platform::Status load_backoff(const platform::ConfigTable& table, BackoffOptions& options);

class Backoff {
 public:
  explicit Backoff(const BackoffOptions& options = {}) : options_(options), delay_(options.initial_ns) {}

  bool due(platform::TimeNs now_ns) const { return now_ns >= next_attempt_ns_; }
  platform::TimeNs next_attempt_ns() const { return next_attempt_ns_; }
  platform::TimeNs delay_ns() const { return delay_; }
  // Attempts since the last success.
  int failures() const { return failures_; }

  void failed(platform::TimeNs now_ns) {
    next_attempt_ns_ = now_ns + delay_;
    delay_ = std::min(delay_ * 2, options_.max_ns);
    ++failures_;
  }
  // The device was lost: the first attempt is due after the initial delay.
  void lost(platform::TimeNs now_ns) {
    delay_ = options_.initial_ns;
    failures_ = 0;
    next_attempt_ns_ = now_ns + delay_;
  }
  void succeeded() {
    delay_ = options_.initial_ns;
    next_attempt_ns_ = 0;
    failures_ = 0;
  }

 private:
  BackoffOptions options_;
  platform::TimeNs delay_;
  platform::TimeNs next_attempt_ns_ = 0;
  int failures_ = 0;
};

// The read() path of a driver whose device is closed: waits (within timeout_ns; negative = no
// limit) until the next attempt is due, then calls reopen() -> platform::Status. Returns nullopt
// when the device is open again (the caller goes on to read a frame), else the ReadResult read()
// returns: kTimeout while waiting, kError naming the failed attempt and when the next one is.
template <typename Reopen>
std::optional<ReadResult> reconnect(Backoff& backoff, const std::string& name, platform::TimeNs timeout_ns,
                                    Reopen&& reopen) {
  platform::TimeNs now = platform::now_ns();
  if (!backoff.due(now)) {
    const platform::TimeNs wait = backoff.next_attempt_ns() - now;
    if (timeout_ns >= 0 && wait > timeout_ns) {
      platform::sleep_until_ns(now + timeout_ns);
      return ReadResult{ReadStatus::kTimeout, {}};
    }
    platform::sleep_until_ns(backoff.next_attempt_ns());
    now = platform::now_ns();
  }
  platform::Status status = reopen();
  if (status) {
    backoff.succeeded();
    return std::nullopt;
  }
  backoff.failed(now);
  return ReadResult{
      ReadStatus::kError,
      fmt::format("{}: reconnect attempt {} failed: {}; next attempt in {} ms", name, backoff.failures(),
                  status.message(), platform::ns_to_ms(backoff.next_attempt_ns() - now))};
}

// The device was lost (the caller has closed it): counts it, schedules the first reconnect and
// logs the message under `logger`; returns the kError read() reports, ending in "; reconnecting".
ReadResult report_lost(Backoff& backoff, std::uint64_t& disconnects, const std::string& logger,
                       std::string message);
// After a successful open: from the second one on, counts a reconnect and logs it.
void report_opened(bool& ever_opened, std::uint64_t& reconnects, const std::string& logger,
                   const std::string& name);

// Maps a device's clock (a camera's tick counter, an adapter's millisecond stamp) onto the pipeline
// clock from (device time, host receive time) pairs. Transport latency only ever delays a frame, so
// the smallest host - device difference seen is the best offset; it is allowed to rise by
// drift_ppm of the elapsed time so a device clock that runs slow is followed too (one that runs
// fast lowers the minimum by itself). Mapped times are never later than their receive time.
//
// A device clock that steps (PTP taking a new grandmaster, a camera's clock set, a wall-clock stamp
// stepped by NTP) is no drift: a step back would otherwise map every later frame that far into the
// past, where no odometry is, and the run would stop making keyframes. No transport delays a frame
// by `max_delay_ns`, so a difference that far from the offset is a step, and the mapping starts
// again from that pair (counted: steps()).
class ClockMapper {
 public:
  explicit ClockMapper(double drift_ppm = 200.0, platform::TimeNs max_delay_ns = platform::kNsPerSecond)
      : drift_(drift_ppm * 1e-6), max_delay_ns_(max_delay_ns) {}

  platform::TimeNs map(platform::TimeNs device_ns, platform::TimeNs host_ns) {
    const platform::TimeNs candidate = host_ns - device_ns;
    if (!have_) {
      offset_ = candidate;
      have_ = true;
    } else {
      offset_ += static_cast<platform::TimeNs>(drift_ * static_cast<double>(host_ns - last_host_ns_));
      if (candidate - offset_ > max_delay_ns_ || offset_ - candidate > max_delay_ns_) {
        last_step_ns_ = offset_ - candidate;  // > 0: the device clock stepped forward
        ++steps_;
        offset_ = candidate;
      }
      offset_ = std::min(offset_, candidate);
    }
    last_host_ns_ = host_ns;
    return device_ns + offset_;
  }
  // After a reconnect the device clock may have restarted.
  void reset() { have_ = false; }
  // Steps of the device clock seen so far, and the last one's size (> 0: forward).
  std::uint64_t steps() const { return steps_; }
  platform::TimeNs last_step_ns() const { return last_step_ns_; }

 private:
  double drift_;
  platform::TimeNs max_delay_ns_;
  bool have_ = false;
  platform::TimeNs offset_ = 0;
  platform::TimeNs last_host_ns_ = 0;
  std::uint64_t steps_ = 0;
  platform::TimeNs last_step_ns_ = 0;
};

}  // namespace retrace::drivers::device
