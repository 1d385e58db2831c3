// Fuzzes candump::parse_log, and checks that every frame it accepts formats and parses back to itself.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/can/candump/candump.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::drivers;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto records = candump::parse_log(text, "fuzz.log");
  if (!records) return 0;
  for (const auto& record : records.value()) {
    const std::string line = candump::format_line(record.frame, record.interface);
    auto again = candump::parse_line(line);
    if (!again || !(again->frame == record.frame) || again->interface != record.interface) __builtin_trap();
  }
  return 0;
}
