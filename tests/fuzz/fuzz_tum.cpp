// Fuzzes the groundtruth.tum parser; accepted trajectories must be strictly increasing and unit.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/recording/recording.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::drivers::recording;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto trajectory = parse_tum(text, "groundtruth.tum");
  if (!trajectory) return 0;
  const auto& samples = trajectory->samples();
  for (std::size_t i = 0; i < samples.size(); ++i) {
    if (i > 0 && samples[i].t_ns <= samples[i - 1].t_ns) __builtin_trap();
    if (std::abs(samples[i].pose.q.norm() - 1.0) > 1e-9) __builtin_trap();
  }
  return 0;
}
