// A signal's place in a CAN frame as a DBC file describes it: start bit, length, byte order, sign,
// and the linear scaling physical = raw * factor + offset.
//
// Bit numbering is DBC's: bit b is bit (b % 8) of data byte b / 8, bit 0 being the least
// significant. An Intel (little-endian, "@1") signal starts at its least significant bit and grows
// upwards through the bytes; a Motorola (big-endian, "@0") signal starts at its most significant bit
// and continues with the next lower bit, going from bit 0 of one byte to bit 7 of the next byte.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "drivers/can/can_bus.h"
#include "platform/result.h"

namespace retrace::drivers {

struct CanBitField {
  std::uint32_t id = 0;     // frame identifier, without flag bits
  bool extended = false;    // 29-bit identifier
  int start_bit = 0;        // DBC start bit (see above), 0..63
  int length = 0;           // 1..64 bits
  bool big_endian = false;  // Motorola ("@0")
  bool is_signed = false;   // two's complement ("-")
  double factor = 1.0;
  double offset = 0.0;

  bool operator==(const CanBitField&) const = default;
};

// Checks that the field lies inside 8 data bytes; the message names what is wrong.
platform::Status validate(const CanBitField& field);
// The number of data bytes a frame needs to carry the whole field.
int bytes_needed(const CanBitField& field);
// The raw bits (zero-extended), or nullopt when the frame is too short. No id check.
std::optional<std::uint64_t> extract_raw(const CanBitField& field, const CanFrame& frame);
// raw (sign-extended when is_signed) * factor + offset, or nullopt when the frame is not a data
// frame with the field's identifier or is too short.
std::optional<double> decode(const CanBitField& field, const CanFrame& frame);
// Writes raw bits into a frame's data (for tests and simulators); length is not changed.
void insert_raw(const CanBitField& field, std::uint64_t raw, CanFrame& frame);

}  // namespace retrace::drivers
