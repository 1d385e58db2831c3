// SLCAN message parsing and formatting.
#include "drivers/can/slcan/slcan.h"

#include <array>

#include <fmt/format.h>

#include "platform/text.h"

namespace retrace::drivers::slcan {

using platform::make_error;

namespace {

bool is_hex(char c) { return (c >= '0' && c <= '9') || (c >= 'A' && c <= 'F') || (c >= 'a' && c <= 'f'); }

std::optional<std::uint32_t> hex(std::string_view text) {
  for (char c : text) {
    if (!is_hex(c)) return std::nullopt;
  }
  const auto value = platform::parse_hex(text);
  if (!value) return std::nullopt;
  return static_cast<std::uint32_t>(*value);
}

// Control characters would garble a log line; show them escaped.
std::string printable(std::string_view text) {
  std::string out;
  for (char c : text.substr(0, 40)) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u > 0x7E)
      out += fmt::format("\\x{:02X}", u);
    else
      out += c;
  }
  if (text.size() > 40) out += "...";
  return out;
}

}  // namespace

platform::Result<Received> parse_frame(std::string_view message) {
  if (message.empty()) return make_error("empty SLCAN message: expected a frame (t, T, r or R)");
  const char kind = message[0];
  if (kind != 't' && kind != 'T' && kind != 'r' && kind != 'R') {
    return make_error("SLCAN message '{}': expected a frame starting with t, T, r or R", printable(message));
  }
  Received out;
  CanFrame& frame = out.frame;
  frame.extended = kind == 'T' || kind == 'R';
  frame.remote = kind == 'r' || kind == 'R';
  const std::size_t id_digits = frame.extended ? 8 : 3;
  if (message.size() < 1 + id_digits + 1) {
    return make_error("SLCAN message '{}': too short for a {} identifier and a length digit",
                      printable(message), frame.extended ? "8-digit" : "3-digit");
  }
  const auto id = hex(message.substr(1, id_digits));
  if (!id) return make_error("SLCAN message '{}': identifier is not hexadecimal", printable(message));
  if (*id > (frame.extended ? 0x1FFFFFFFu : 0x7FFu)) {
    return make_error("SLCAN message '{}': identifier exceeds {} bits", printable(message),
                      frame.extended ? 29 : 11);
  }
  frame.id = *id;
  const char dlc = message[1 + id_digits];
  if (dlc < '0' || dlc > '8') {
    return make_error("SLCAN message '{}': length '{}' must be a digit 0..8", printable(message),
                      printable({&dlc, 1}));
  }
  frame.length = static_cast<std::uint8_t>(dlc - '0');
  const std::size_t data_start = 2 + id_digits;
  const std::size_t data_digits = frame.remote ? 0 : 2u * frame.length;
  const std::size_t bare = data_start + data_digits;
  if (message.size() != bare && message.size() != bare + 4) {
    return make_error("SLCAN message '{}': expected {} characters (or {} with a timestamp), got {}",
                      printable(message), bare, bare + 4, message.size());
  }
  for (std::size_t i = 0; i < data_digits; i += 2) {
    const auto byte = hex(message.substr(data_start + i, 2));
    if (!byte)
      return make_error("SLCAN message '{}': data byte {} is not hexadecimal", printable(message), i / 2);
    frame.data[i / 2] = static_cast<std::uint8_t>(*byte);
  }
  if (message.size() == bare + 4) {
    const auto ms = hex(message.substr(bare, 4));
    if (!ms || *ms >= kTimestampWrapMs) {
      return make_error("SLCAN message '{}': timestamp must be 4 hex digits below 60000 ms",
                        printable(message));
    }
    out.timestamp_ms = static_cast<std::uint16_t>(*ms);
  }
  return out;
}

std::string format_frame(const CanFrame& frame, std::optional<std::uint16_t> timestamp_ms) {
  std::string out;
  const char kind = frame.remote ? (frame.extended ? 'R' : 'r') : (frame.extended ? 'T' : 't');
  out += kind;
  out += frame.extended ? fmt::format("{:08X}", frame.id & 0x1FFFFFFFu)
                        : fmt::format("{:03X}", frame.id & 0x7FFu);
  const unsigned length = frame.length > 8 ? 8u : frame.length;
  out += static_cast<char>('0' + length);
  if (!frame.remote) {
    for (unsigned i = 0; i < length; ++i) out += fmt::format("{:02X}", frame.data[i]);
  }
  if (timestamp_ms) out += fmt::format("{:04X}", *timestamp_ms % kTimestampWrapMs);
  return out;
}

platform::Result<std::string> bitrate_command(int bitrate) {
  static constexpr std::array<int, 9> kRates = {10000,  20000,  50000,  100000, 125000,
                                                250000, 500000, 800000, 1000000};
  for (std::size_t i = 0; i < kRates.size(); ++i) {
    if (kRates[i] == bitrate) return fmt::format("S{}", i);
  }
  return make_error(
      "bit rate {} is not an SLCAN rate (10000, 20000, 50000, 100000, 125000, 250000, 500000, "
      "800000, 1000000)",
      bitrate);
}

}  // namespace retrace::drivers::slcan
