// J1939 messages that carry wheel odometry on agricultural and forestry machines.
//   CCVS  (PGN 65265, 0xFEF1): SPN 84 wheel-based vehicle speed, bytes 2-3 (1-based), little-endian,
//                              1/256 km/h per bit, 0..250.996 km/h; 0xFExx error, 0xFFxx not available.
//   VDC2  (PGN 61449, 0xF009): SPN 1808 yaw rate, bytes 4-5, little-endian, 1/8192 rad/s per bit,
//                              offset -3.92 rad/s (positive = counter-clockwise seen from above).
// Unused bytes are sent as 0xFF ("not available"), as J1939 requires.
#pragma once

#include <cstdint>
#include <optional>

#include "drivers/can/can_bus.h"

namespace retrace::drivers::j1939 {

constexpr std::uint32_t kPgnCcvs = 65265;
constexpr std::uint32_t kPgnVdc2 = 61449;
constexpr std::uint8_t kDefaultPriority = 6;

// The 29-bit identifier of a PDU2 (broadcast) message: priority, PGN, source address.
std::uint32_t make_id(std::uint32_t pgn, std::uint8_t source_address, std::uint8_t priority = kDefaultPriority);
// The PGN of an identifier (PDU1 destination byte masked out).
std::uint32_t pgn_of(std::uint32_t id);
std::uint8_t source_of(std::uint32_t id);

// Speed is clamped to the signal's range; negative speeds (reversing) are sent as their magnitude,
// as CCVS has no sign.
CanFrame encode_ccvs(platform::TimeNs t_ns, double speed_mps, std::uint8_t source_address);
// The wheel-based speed in m/s, or nullopt if the frame is not CCVS or the value is not available.
std::optional<double> decode_ccvs_speed_mps(const CanFrame& frame);

CanFrame encode_vdc2(platform::TimeNs t_ns, double yaw_rate_rad_s, std::uint8_t source_address);
std::optional<double> decode_vdc2_yaw_rate(const CanFrame& frame);

}  // namespace retrace::drivers::j1939
