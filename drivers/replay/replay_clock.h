// ReplayClock: the one time base of all replay devices of a recording (every camera and CAN bus),
// so their outputs interleave as they did when recorded. In kRecordedPace mode recording time t maps
// to wall time anchor + (t - origin), and a device sleeps until its next item is due; in
// kAsFastAsPossible mode nothing waits and the consumer's backpressure sets the pace.
//
// The wall clock is a ClockSource so tests can substitute a fake one and check the pacing without
// ever measuring wall-clock time.
//
// Thread-safety: every member may be called from any thread. The anchor is set once (atomically,
// by start() or the first wait) and never changes; the ClockSource must itself be thread-safe.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>

#include "platform/clock.h"

namespace retrace::drivers {

class ClockSource {
 public:
  virtual ~ClockSource() = default;
  virtual platform::TimeNs now_ns() = 0;
  virtual void sleep_until_ns(platform::TimeNs deadline_ns) = 0;
};

// platform::now_ns() and platform::sleep_until_ns(): CLOCK_MONOTONIC.
ClockSource& monotonic_clock();

class ReplayClock {
 public:
  enum class Mode { kRecordedPace, kAsFastAsPossible };

  // `origin_ns`: the recording time that maps to the moment of start(), normally the recording's
  // first timestamp. `source` is borrowed and must outlive the clock.
  ReplayClock(Mode mode, platform::TimeNs origin_ns, ClockSource& source = monotonic_clock());
  ReplayClock(const ReplayClock&) = delete;
  ReplayClock& operator=(const ReplayClock&) = delete;

  // Anchors the origin to now. Only the first call (or the first wait) counts.
  void start();
  // Waits until recording time t_ns is due, for at most timeout_ns (a negative timeout: no limit).
  // True when due (at once in kAsFastAsPossible mode), false if the timeout came first.
  bool wait_until(platform::TimeNs t_ns, platform::TimeNs timeout_ns);
  // The wall time (on the source's clock) at which recording time t_ns is due; starts the clock.
  platform::TimeNs due_ns(platform::TimeNs t_ns);

  platform::TimeNs now_ns() { return source_.now_ns(); }
  Mode mode() const { return mode_; }
  platform::TimeNs origin_ns() const { return origin_ns_; }

 private:
  const Mode mode_;
  const platform::TimeNs origin_ns_;
  ClockSource& source_;
  static constexpr platform::TimeNs kUnset = INT64_MIN;
  std::atomic<platform::TimeNs> anchor_ns_{kUnset};
};

// A recording or log played several times back to back (`bench pipeline --repeat`, a candump bus
// with `loop`): pass k plays every item k * period_ns later than recorded, so time, and the distance
// integrated from wheel speed, keep increasing, and a short recording stands in for a long run.
struct ReplayPasses {
  int count = 1;                   // passes to play; 0: endless
  platform::TimeNs period_ns = 0;  // how much later each pass starts than the one before

  // The period for items spanning [first_ns, last_ns]: the span plus one mean interval between
  // items, so the next pass's first item never shares a time with this pass's last (1 s with
  // fewer than two items).
  static platform::TimeNs period_of(platform::TimeNs first_ns, platform::TimeNs last_ns, std::size_t items);
  bool last(int pass) const { return count != 0 && pass + 1 >= count; }
  platform::TimeNs offset_ns(int pass) const { return static_cast<platform::TimeNs>(pass) * period_ns; }
  // A time of a later pass mapped back into the first (the one ground truth describes); `origin_ns`
  // is the first pass's start.
  platform::TimeNs in_first_pass(platform::TimeNs t_ns, platform::TimeNs origin_ns) const {
    return period_ns > 0 && t_ns >= origin_ns ? origin_ns + (t_ns - origin_ns) % period_ns : t_ns;
  }
};

constexpr const char* to_string(ReplayClock::Mode mode) {
  return mode == ReplayClock::Mode::kRecordedPace ? "recorded pace" : "as fast as possible";
}

}  // namespace retrace::drivers
