// The one clock of the pipeline: monotonic nanoseconds (CLOCK_MONOTONIC). Capture timestamps, queue
// timestamps and latency measurements all use it, so differences between them are meaningful.
#pragma once

#include <cstdint>
#include <string>

namespace retrace::platform {

using TimeNs = std::int64_t;

constexpr TimeNs kNsPerMs = 1'000'000;
constexpr TimeNs kNsPerSecond = 1'000'000'000;

// Current time on CLOCK_MONOTONIC, in nanoseconds.
TimeNs now_ns();

// Sleeps until now_ns() >= deadline (absolute, monotonic). Returns at once if it has passed.
void sleep_until_ns(TimeNs deadline);

// The wall-clock time now as ISO 8601 UTC ("2026-12-13T20:41:07Z"), for provenance records.
std::string utc_timestamp();

constexpr double ns_to_seconds(TimeNs t) { return static_cast<double>(t) * 1e-9; }
constexpr double ns_to_ms(TimeNs t) { return static_cast<double>(t) * 1e-6; }

}  // namespace retrace::platform
