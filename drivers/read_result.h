// ReadResult: what a device's read() returns, shared by every Camera and CanBus.
#pragma once

#include <string>

namespace retrace::drivers {

enum class ReadStatus {
  kOk,           // an item was read
  kTimeout,      // nothing arrived within the timeout; try again
  kEndOfStream,  // the source is finished (a replay reached its end); nothing more will come
  kError,        // the device failed; the message says how
};

struct ReadResult {
  ReadStatus status = ReadStatus::kOk;
  std::string message;  // set for kError
};

}  // namespace retrace::drivers
