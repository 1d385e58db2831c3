// Fuzzes the recording.yaml reader; whatever it accepts, the writer's formatting must read back.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/recording/recording.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::drivers::recording;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto info = parse_recording_yaml(text, "recording.yaml");
  if (!info) return 0;
  auto again = parse_recording_yaml(format_recording_yaml(*info), "recording.yaml (formatted)");
  if (!again) __builtin_trap();
  if (again->cameras.size() != info->cameras.size() ||
      again->can_signals.size() != info->can_signals.size()) {
    __builtin_trap();
  }
  return 0;
}
