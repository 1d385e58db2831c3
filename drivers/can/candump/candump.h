// can-utils `candump -l` log format, one frame per line:
//   (1436509052.249713) can0 18FEF100#FF0A1BFFFFFFFFFF
//   (1436509052.250112) can0 123#R          remote frame
//   (1436509052.250300) can0 20000080#0000000000000000   error frame (CAN_ERR_FLAG in the id)
// The timestamp is seconds with exactly six decimals; identifiers of 3 hex digits are standard,
// of 8 hex digits extended. Parsing is strict and every error names the line. Hex digits of either
// case are accepted (as can-utils' own parser does); formatting writes upper case, zero-padded
// seconds (like candump) and truncates the timestamp to whole microseconds, so
// parse_line(format_line(f)) == f for every frame whose t_ns is a multiple of 1000, error frames
// being non-extended and remote frames carrying zero data bytes. CAN FD is not supported.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "drivers/can/can_bus.h"
#include "platform/result.h"

namespace retrace::drivers::candump {

struct Record {
  CanFrame frame;
  std::string interface;  // "can0"
};

// Parses one line (no line ending). Errors describe the field at fault, without a location.
platform::Result<Record> parse_line(std::string_view line);
// Formats a frame as one line (no line ending), the inverse of parse_line.
std::string format_line(const CanFrame& frame, std::string_view interface);

// Parses a whole log. Errors read "<source>:<line>: <what>". Timestamps must not decrease.
platform::Result<std::vector<Record>> parse_log(std::string_view text, const std::string& source);

}  // namespace retrace::drivers::candump
