// ReplayClock: maps recording time to wall time for paced replay.
#include "drivers/replay/replay_clock.h"

#include <algorithm>

namespace retrace::drivers {
namespace {

class MonotonicClock final : public ClockSource {
 public:
  platform::TimeNs now_ns() override { return platform::now_ns(); }
  void sleep_until_ns(platform::TimeNs deadline_ns) override { platform::sleep_until_ns(deadline_ns); }
};

}  // namespace

ClockSource& monotonic_clock() {
  static MonotonicClock clock;
  return clock;
}

ReplayClock::ReplayClock(Mode mode, platform::TimeNs origin_ns, ClockSource& source)
    : mode_(mode), origin_ns_(origin_ns), source_(source) {}

void ReplayClock::start() {
  platform::TimeNs expected = kUnset;
  anchor_ns_.compare_exchange_strong(expected, source_.now_ns());
}

platform::TimeNs ReplayClock::due_ns(platform::TimeNs t_ns) {
  start();
  return anchor_ns_.load() + (t_ns - origin_ns_);
}

bool ReplayClock::wait_until(platform::TimeNs t_ns, platform::TimeNs timeout_ns) {
  if (mode_ == Mode::kAsFastAsPossible) return true;
  const platform::TimeNs due = due_ns(t_ns);
  const platform::TimeNs now = source_.now_ns();
  if (now >= due) return true;
  if (timeout_ns >= 0 && due - now > timeout_ns) {
    source_.sleep_until_ns(now + timeout_ns);
    return false;
  }
  source_.sleep_until_ns(due);
  return true;
}

platform::TimeNs ReplayPasses::period_of(platform::TimeNs first_ns, platform::TimeNs last_ns,
                                         std::size_t items) {
  if (items < 2 || last_ns <= first_ns) return platform::kNsPerSecond;
  const platform::TimeNs span = last_ns - first_ns;
  return span + std::max<platform::TimeNs>(span / static_cast<platform::TimeNs>(items - 1), 1);
}

}  // namespace retrace::drivers
