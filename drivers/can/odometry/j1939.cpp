// J1939 CCVS / VDC2 encoding and decoding. Scalings are those of SAE J1939-71 for SPN 84 and SPN 1808;
// raw values above 0xFAFF are the standard's error (0xFExx), "not available" (0xFFxx) and reserved
// ranges, which decode to nullopt rather than to a number.
#include "drivers/can/odometry/j1939.h"

#include <algorithm>
#include <cmath>

namespace retrace::drivers::j1939 {
namespace {

constexpr std::uint16_t kMaxValid16 = 0xFAFF;  // largest raw 16-bit value that carries data
constexpr std::uint16_t kNotAvailable16 = 0xFFFF;
constexpr double kSpeedKmhPerBit = 1.0 / 256.0;
constexpr double kYawRadPerBit = 1.0 / 8192.0;
constexpr double kYawOffset = -3.92;

std::uint16_t quantize(double value, double per_bit, double offset) {
  if (!std::isfinite(value)) return kNotAvailable16;
  const double raw = std::round((value - offset) / per_bit);
  return static_cast<std::uint16_t>(std::clamp(raw, 0.0, static_cast<double>(kMaxValid16)));
}

CanFrame make_frame(platform::TimeNs t_ns, std::uint32_t pgn, std::uint8_t source_address) {
  CanFrame frame;
  frame.t_ns = t_ns;
  frame.id = make_id(pgn, source_address);
  frame.extended = true;
  frame.length = 8;
  frame.data.fill(0xFF);
  return frame;
}

// The 16-bit little-endian raw value at 0-based byte `first`, or nullopt if the frame is not a
// data frame of `pgn` or is too short.
std::optional<std::uint16_t> raw16(const CanFrame& frame, std::uint32_t pgn, std::size_t first) {
  if (!frame.extended || frame.remote || frame.error || pgn_of(frame.id) != pgn) return std::nullopt;
  if (frame.length < first + 2) return std::nullopt;
  const auto raw = static_cast<std::uint16_t>(frame.data[first] | (frame.data[first + 1] << 8));
  if (raw > kMaxValid16) return std::nullopt;
  return raw;
}

}  // namespace

std::uint32_t make_id(std::uint32_t pgn, std::uint8_t source_address, std::uint8_t priority) {
  return (static_cast<std::uint32_t>(priority & 0x7) << 26) | ((pgn & 0x3FFFF) << 8) | source_address;
}

std::uint32_t pgn_of(std::uint32_t id) {
  std::uint32_t pgn = (id >> 8) & 0x3FFFF;
  const std::uint32_t pdu_format = (pgn >> 8) & 0xFF;
  // PDU1 (PF < 240) puts a destination address in the PS byte; it is not part of the PGN.
  if (pdu_format < 240) pgn &= 0x3FF00;
  return pgn;
}

std::uint8_t source_of(std::uint32_t id) { return static_cast<std::uint8_t>(id & 0xFF); }

CanFrame encode_ccvs(platform::TimeNs t_ns, double speed_mps, std::uint8_t source_address) {
  CanFrame frame = make_frame(t_ns, kPgnCcvs, source_address);
  const std::uint16_t raw = quantize(std::abs(speed_mps) * 3.6, kSpeedKmhPerBit, 0.0);
  frame.data[1] = static_cast<std::uint8_t>(raw & 0xFF);
  frame.data[2] = static_cast<std::uint8_t>(raw >> 8);
  return frame;
}

std::optional<double> decode_ccvs_speed_mps(const CanFrame& frame) {
  const auto raw = raw16(frame, kPgnCcvs, 1);
  if (!raw) return std::nullopt;
  return static_cast<double>(*raw) * kSpeedKmhPerBit / 3.6;
}

CanFrame encode_vdc2(platform::TimeNs t_ns, double yaw_rate_rad_s, std::uint8_t source_address) {
  CanFrame frame = make_frame(t_ns, kPgnVdc2, source_address);
  const std::uint16_t raw = quantize(yaw_rate_rad_s, kYawRadPerBit, kYawOffset);
  frame.data[3] = static_cast<std::uint8_t>(raw & 0xFF);
  frame.data[4] = static_cast<std::uint8_t>(raw >> 8);
  return frame;
}

std::optional<double> decode_vdc2_yaw_rate(const CanFrame& frame) {
  const auto raw = raw16(frame, kPgnVdc2, 3);
  if (!raw) return std::nullopt;
  return static_cast<double>(*raw) * kYawRadPerBit + kYawOffset;
}

}  // namespace retrace::drivers::j1939
