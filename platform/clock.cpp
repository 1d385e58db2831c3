#include "platform/clock.h"

#include <cerrno>
#include <ctime>

namespace retrace::platform {

TimeNs now_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<TimeNs>(ts.tv_sec) * kNsPerSecond + ts.tv_nsec;
}

void sleep_until_ns(TimeNs deadline) {
  timespec ts{};
  ts.tv_sec = deadline / kNsPerSecond;
  ts.tv_nsec = deadline % kNsPerSecond;
  // TIMER_ABSTIME sleeps to the deadline without drift; EINTR just means try again.
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

std::string utc_timestamp() {
  const std::time_t now = std::time(nullptr);
  std::tm utc{};
  gmtime_r(&now, &utc);
  char text[32] = {};
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", &utc);
  return text;
}

}  // namespace retrace::platform
