// Bit-field extraction in DBC numbering, Intel and Motorola.
#include "drivers/can/bit_field.h"

namespace retrace::drivers {
namespace {

// The position after `bit` when walking a Motorola signal from its MSB towards its LSB: down within
// a byte, then from bit 0 of byte n to bit 7 of byte n + 1.
int motorola_next(int bit) { return bit % 8 == 0 ? bit + 15 : bit - 1; }

// The bit position of the field's end in the highest byte it touches: its MSB for Intel, its LSB
// for Motorola (which walks towards higher bytes as it goes to less significant bits).
int last_bit_position(const CanBitField& field) {
  if (!field.big_endian) return field.start_bit + field.length - 1;
  int bit = field.start_bit;
  for (int i = 1; i < field.length; ++i) bit = motorola_next(bit);
  return bit;
}

}  // namespace

platform::Status validate(const CanBitField& field) {
  if (field.length < 1 || field.length > 64) {
    return platform::make_error("length {} is outside 1..64 bits", field.length);
  }
  if (field.start_bit < 0 || field.start_bit > 63) {
    return platform::make_error("start bit {} is outside 0..63", field.start_bit);
  }
  const int last = last_bit_position(field);
  if (last > 63) {
    return platform::make_error("{} signal of {} bits starting at bit {} does not fit in 8 bytes",
                                field.big_endian ? "Motorola" : "Intel", field.length, field.start_bit);
  }
  if (field.id > (field.extended ? 0x1FFFFFFFu : 0x7FFu)) {
    return platform::make_error("identifier 0x{:X} exceeds {} bits", field.id, field.extended ? 29 : 11);
  }
  return {};
}

int bytes_needed(const CanBitField& field) { return last_bit_position(field) / 8 + 1; }

std::optional<std::uint64_t> extract_raw(const CanBitField& field, const CanFrame& frame) {
  if (bytes_needed(field) > frame.length) return std::nullopt;
  auto bit_at = [&](int b) -> std::uint64_t {
    return (frame.data[static_cast<std::size_t>(b / 8)] >> (b % 8)) & 1u;
  };
  std::uint64_t raw = 0;
  if (field.big_endian) {
    int bit = field.start_bit;
    for (int i = 0; i < field.length; ++i, bit = motorola_next(bit)) raw = (raw << 1) | bit_at(bit);
  } else {
    for (int i = 0; i < field.length; ++i) raw |= bit_at(field.start_bit + i) << i;
  }
  return raw;
}

std::optional<double> decode(const CanBitField& field, const CanFrame& frame) {
  if (frame.error || frame.remote || frame.id != field.id || frame.extended != field.extended)
    return std::nullopt;
  const auto raw = extract_raw(field, frame);
  if (!raw) return std::nullopt;
  double value = static_cast<double>(*raw);
  if (field.is_signed && field.length < 64 && ((*raw >> (field.length - 1)) & 1u)) {
    value = static_cast<double>(static_cast<std::int64_t>(*raw) - (std::int64_t{1} << field.length));
  } else if (field.is_signed && field.length == 64) {
    value = static_cast<double>(static_cast<std::int64_t>(*raw));
  }
  return value * field.factor + field.offset;
}

void insert_raw(const CanBitField& field, std::uint64_t raw, CanFrame& frame) {
  auto set_bit = [&](int b, std::uint64_t v) {
    auto& byte = frame.data[static_cast<std::size_t>(b / 8)];
    byte = static_cast<std::uint8_t>((byte & ~(1u << (b % 8))) | ((v & 1u) << (b % 8)));
  };
  if (field.big_endian) {
    int bit = field.start_bit;
    for (int i = field.length - 1; i >= 0; --i, bit = motorola_next(bit)) set_bit(bit, raw >> i);
  } else {
    for (int i = 0; i < field.length; ++i) set_bit(field.start_bit + i, raw >> i);
  }
}

}  // namespace retrace::drivers
