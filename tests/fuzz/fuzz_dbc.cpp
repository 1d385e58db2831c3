// Fuzzes dbc::parse, and checks that every signal it accepts fits its message and decodes from a
// full frame of that message without reading past the data.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/can/dbc/dbc.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::drivers;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto db = dbc::parse(text, "fuzz.dbc");
  if (!db) return 0;
  for (const auto& message : db->messages) {
    CanFrame frame;
    frame.id = message.id;
    frame.extended = message.extended;
    frame.length = static_cast<std::uint8_t>(message.length);
    frame.data.fill(0xA5);
    for (const auto& signal : message.signals) {
      if (!validate(signal.field) || bytes_needed(signal.field) > message.length) __builtin_trap();
      if (!extract_raw(signal.field, frame) || !decode(signal.field, frame)) __builtin_trap();
    }
  }
  return 0;
}
