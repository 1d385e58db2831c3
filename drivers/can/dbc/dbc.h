// DBC files (Vector's CAN database format, the form vehicle makers ship signal definitions in):
// the messages (BO_) and their signals (SG_) are read; comments (CM_), attributes (BA_DEF_, BA_,
// ...), value tables (VAL_, VAL_TABLE_) and the other sections are tolerated and skipped.
//
//   BO_ 2364539904 CCVS: 8 Vector__XXX
//    SG_ WheelBasedVehicleSpeed : 8|16@1+ (0.00390625,0) [0|250.996] "km/h" Vector__XXX
//
// A message id with bit 31 set is extended (29 bits). Multiplexed signals (" M", " m3") and float
// signals (SIG_VALTYPE_) are refused with an error rather than decoded wrongly. Every error reads
// "<source>:<line>:<column>: <what was expected>, got '<token>'".
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/can/bit_field.h"
#include "platform/result.h"

namespace retrace::drivers::dbc {

struct Signal {
  std::string name;
  CanBitField field;  // id and extended copied from the message
  double minimum = 0;
  double maximum = 0;
  std::string unit;
  std::vector<std::string> receivers;
  int line = 0;  // where it was defined, for messages
};

struct Message {
  std::uint32_t id = 0;  // without the extended flag
  bool extended = false;
  std::string name;
  int length = 0;  // DLC, bytes
  std::string transmitter;
  std::vector<Signal> signals;
  int line = 0;
};

struct Database {
  std::string source;
  std::vector<std::string> nodes;
  std::vector<Message> messages;

  const Message* find_message(std::string_view name) const;
  // The signal `signal` of message `message`; the error names what is missing and what exists.
  platform::Result<Signal> find_signal(std::string_view message, std::string_view signal) const;
};

platform::Result<Database> parse(std::string_view text, const std::string& source);
platform::Result<Database> load(const std::string& path);

}  // namespace retrace::drivers::dbc
