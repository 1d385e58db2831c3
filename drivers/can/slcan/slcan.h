// SLCAN (Lawicel CAN232/CANUSB ASCII protocol, spoken by CANable, USBtin and many USB-serial CAN
// adapters): every message ends with '\r'; the adapter answers a command with '\r' (done) or BEL
// ('\a', refused).
//
//   tiiildd...[ssss]       standard data frame: 3 hex id digits, 1 length digit, 2 hex per byte
//   Tiiiiiiiildd...[ssss]  extended data frame: 8 hex id digits
//   riiil[ssss] / Riiiiiiiil[ssss]   remote frames (length, no data)
//   ssss                   optional timestamp (after "Z1"): milliseconds 0..59999, 4 hex digits,
//                          wrapping every minute
//   Sn   bit rate: S0 10k, S1 20k, S2 50k, S3 100k, S4 125k, S5 250k, S6 500k, S7 800k, S8 1M
//   O / L / C   open / open listen-only / close the channel;  Zn  timestamps on (1) or off (0)
//
// Parsing is strict (used on bytes from a serial line that can be noisy); errors say what was
// expected, never throw.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "drivers/can/can_bus.h"
#include "platform/result.h"

namespace retrace::drivers::slcan {

constexpr std::uint32_t kTimestampWrapMs = 60000;

struct Received {
  CanFrame frame;                             // t_ns not set
  std::optional<std::uint16_t> timestamp_ms;  // when the adapter sends timestamps
};

// Parses one frame message without its '\r'.
platform::Result<Received> parse_frame(std::string_view message);
// Formats a frame message without the '\r' (what an adapter sends, or what a host transmits).
std::string format_frame(const CanFrame& frame, std::optional<std::uint16_t> timestamp_ms = std::nullopt);
// The "Sn" command for a bit rate in bit/s, or an error listing the rates SLCAN has.
platform::Result<std::string> bitrate_command(int bitrate);

}  // namespace retrace::drivers::slcan
