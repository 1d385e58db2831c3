// Fuzzes slcan::parse_frame on every '\r'-separated message of the input, and checks that an
// accepted frame formats and parses back to itself.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/can/slcan/slcan.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::drivers;
  std::string_view text(reinterpret_cast<const char*>(data), size);
  while (!text.empty()) {
    const auto end = text.find('\r');
    const std::string_view message = text.substr(0, end);
    auto received = slcan::parse_frame(message);
    if (received) {
      auto again = slcan::parse_frame(slcan::format_frame(received->frame, received->timestamp_ms));
      if (!again || !(again->frame == received->frame) || again->timestamp_ms != received->timestamp_ms) {
        __builtin_trap();
      }
    }
    if (end == std::string_view::npos) break;
    text.remove_prefix(end + 1);
  }
  return 0;
}
