// can-utils `candump -l` lines: parsing (strict, every error says which field) and formatting.
// The layout follows can-utils' lib.c (sprint_canframe) and candump.c's log mode: "(%010ld.%06ld)
// iface id#data", 3 hex digits for standard and 8 for extended identifiers, error frames as an
// 8-digit identifier carrying CAN_ERR_FLAG, remote frames as "#R" with an optional DLC digit.
#include "drivers/can/candump/candump.h"

#include <cassert>

#include <fmt/format.h>

#include "platform/text.h"

namespace retrace::drivers::candump {
namespace {

using platform::make_error;

constexpr std::uint32_t kErrFlag = 0x20000000;   // CAN_ERR_FLAG of <linux/can.h>
constexpr std::uint32_t kEffMask = 0x1FFFFFFF;   // CAN_EFF_MASK
constexpr std::uint32_t kSffMask = 0x7FF;        // CAN_SFF_MASK
constexpr std::size_t kMaxInterfaceLength = 15;  // IFNAMSIZ - 1
// Beyond this a time in ns would overflow int64 (about 292 years); no real log comes close.
constexpr std::uint64_t kMaxSeconds = 9'000'000'000ULL;

bool is_hex_digit(char c) {
  return (c >= '0' && c <= '9') || (c >= 'A' && c <= 'F') || (c >= 'a' && c <= 'f');
}

bool all_hex(std::string_view text) {
  for (char c : text) {
    if (!is_hex_digit(c)) return false;
  }
  return !text.empty();
}

bool all_digits(std::string_view text) {
  for (char c : text) {
    if (c < '0' || c > '9') return false;
  }
  return !text.empty();
}

platform::Result<platform::TimeNs> parse_timestamp(std::string_view field) {
  if (field.size() < 3 || field.front() != '(' || field.back() != ')') {
    return make_error("timestamp '{}': expected '(seconds.microseconds)'", field);
  }
  const std::string_view inner = field.substr(1, field.size() - 2);
  const auto dot = inner.find('.');
  if (dot == std::string_view::npos) {
    return make_error("timestamp '{}': expected six decimals after a '.'", field);
  }
  const std::string_view seconds = inner.substr(0, dot);
  const std::string_view micros = inner.substr(dot + 1);
  if (!all_digits(seconds)) return make_error("timestamp '{}': seconds are not a decimal number", field);
  if (micros.size() != 6 || !all_digits(micros)) {
    return make_error("timestamp '{}': expected exactly six decimals", field);
  }
  // Leading zeros are normal (candump pads seconds to ten digits); strip them so very long padding
  // does not look like an overflow.
  std::string_view significant = seconds.substr(std::min(seconds.find_first_not_of('0'), seconds.size()));
  if (significant.size() > 10) return make_error("timestamp '{}': seconds out of range", field);
  const auto sec =
      significant.empty() ? std::optional<std::uint64_t>(0) : platform::parse_uint64(significant);
  const auto us = platform::parse_uint64(micros);
  if (!sec || !us || *sec > kMaxSeconds) return make_error("timestamp '{}': seconds out of range", field);
  return static_cast<platform::TimeNs>(*sec) * platform::kNsPerSecond +
         static_cast<platform::TimeNs>(*us) * 1000;
}

platform::Result<CanFrame> parse_frame(std::string_view field) {
  const auto hash = field.find('#');
  if (hash == std::string_view::npos) return make_error("frame '{}': expected '<id>#<data>'", field);
  const std::string_view id_text = field.substr(0, hash);
  const std::string_view payload = field.substr(hash + 1);
  if (!payload.empty() && payload.front() == '#') {
    return make_error("frame '{}': CAN FD frames ('##') are not supported", field);
  }
  CanFrame frame;
  if (!all_hex(id_text) || (id_text.size() != 3 && id_text.size() != 8)) {
    return make_error("frame '{}': identifier '{}' must be 3 (standard) or 8 (extended) hex digits", field,
                      id_text);
  }
  const auto id = platform::parse_hex(id_text);
  if (!id) return make_error("frame '{}': identifier '{}' is not hexadecimal", field, id_text);
  if (id_text.size() == 3) {
    if (*id > kSffMask) return make_error("frame '{}': standard identifier {} exceeds 0x7FF", field, id_text);
    frame.id = static_cast<std::uint32_t>(*id);
  } else if ((*id & ~static_cast<std::uint64_t>(kEffMask)) == kErrFlag) {
    frame.error = true;
    frame.id = static_cast<std::uint32_t>(*id) & kEffMask;
  } else if (*id > kEffMask) {
    return make_error("frame '{}': extended identifier {} exceeds 29 bits", field, id_text);
  } else {
    frame.extended = true;
    frame.id = static_cast<std::uint32_t>(*id);
  }

  if (!payload.empty() && (payload.front() == 'R' || payload.front() == 'r')) {
    if (frame.error) return make_error("frame '{}': an error frame cannot be a remote request", field);
    frame.remote = true;
    const std::string_view dlc = payload.substr(1);
    if (dlc.size() > 1 || (dlc.size() == 1 && (dlc[0] < '0' || dlc[0] > '8'))) {
      return make_error("frame '{}': remote frame length '{}' must be one digit 0..8", field, dlc);
    }
    frame.length = dlc.empty() ? 0 : static_cast<std::uint8_t>(dlc[0] - '0');
    return frame;
  }
  if (payload.size() % 2 != 0) return make_error("frame '{}': data has an odd number of hex digits", field);
  if (payload.size() > 16) return make_error("frame '{}': more than 8 data bytes", field);
  for (std::size_t i = 0; i < payload.size(); i += 2) {
    const std::string_view byte = payload.substr(i, 2);
    if (!all_hex(byte)) return make_error("frame '{}': data byte '{}' is not hexadecimal", field, byte);
    frame.data[i / 2] = static_cast<std::uint8_t>(*platform::parse_hex(byte));
  }
  frame.length = static_cast<std::uint8_t>(payload.size() / 2);
  return frame;
}

}  // namespace

platform::Result<Record> parse_line(std::string_view line) {
  const auto fields = platform::split_whitespace(line);
  if (fields.size() != 3) {
    return make_error("expected 3 fields '(time) interface id#data', got {}", fields.size());
  }
  auto t_ns = parse_timestamp(fields[0]);
  if (!t_ns) return t_ns.error();
  const std::string_view interface = fields[1];
  if (interface.size() > kMaxInterfaceLength) {
    return make_error("interface '{}': longer than {} characters", interface, kMaxInterfaceLength);
  }
  for (char c : interface) {
    if (static_cast<unsigned char>(c) < 0x21 || static_cast<unsigned char>(c) > 0x7E || c == '#' ||
        c == '(') {
      return make_error("interface '{}': invalid character", interface);
    }
  }
  auto frame = parse_frame(fields[2]);
  if (!frame) return frame.error();
  Record record;
  record.frame = *frame;
  record.frame.t_ns = *t_ns;
  record.interface = std::string(interface);
  return record;
}

std::string format_line(const CanFrame& frame, std::string_view interface) {
  assert(frame.t_ns >= 0 && frame.length <= 8);
  // Sub-microsecond digits are truncated: the candump format has microsecond resolution.
  const auto seconds = frame.t_ns / platform::kNsPerSecond;
  const auto micros = (frame.t_ns % platform::kNsPerSecond) / 1000;
  std::string line = fmt::format("({:010d}.{:06d}) {} ", seconds, micros, interface);
  if (frame.error) {
    line += fmt::format("{:08X}#", (frame.id & kEffMask) | kErrFlag);
  } else if (frame.extended) {
    line += fmt::format("{:08X}#", frame.id & kEffMask);
  } else {
    line += fmt::format("{:03X}#", frame.id & kSffMask);
  }
  const std::size_t length = std::min<std::size_t>(frame.length, 8);
  if (frame.remote && !frame.error) {
    line += 'R';
    if (length > 0) line += static_cast<char>('0' + length);
    return line;
  }
  for (std::size_t i = 0; i < length; ++i) line += fmt::format("{:02X}", frame.data[i]);
  return line;
}

platform::Result<std::vector<Record>> parse_log(std::string_view text, const std::string& source) {
  std::vector<Record> records;
  platform::LineReader reader(text);
  std::string_view line;
  platform::TimeNs previous = 0;
  while (reader.next(line)) {
    if (platform::trim(line).empty()) {
      return make_error("{}:{}: empty line (candump logs have one frame on every line)", source,
                        reader.line_number());
    }
    auto record = parse_line(line);
    if (!record) return make_error("{}:{}: {}", source, reader.line_number(), record.message());
    if (!records.empty() && record->frame.t_ns < previous) {
      return make_error("{}:{}: timestamp {} ns is before the previous line's {} ns", source,
                        reader.line_number(), record->frame.t_ns, previous);
    }
    previous = record->frame.t_ns;
    records.push_back(std::move(*record));
  }
  return records;
}

}  // namespace retrace::drivers::candump
