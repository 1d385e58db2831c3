// CanBus: the interface every CAN source implements (SocketCAN, SLCAN serial adapters, candump log
// replay). A CanFrame is a classic CAN 2.0 frame with its receive timestamp on the pipeline clock.
#pragma once

#include <array>
#include <cstdint>
#include <string>

#include "drivers/read_result.h"
#include "platform/clock.h"
#include "platform/result.h"

namespace retrace::drivers {

struct CanFrame {
  platform::TimeNs t_ns = 0;   // receive time (for replay: the time written in the log)
  std::uint32_t id = 0;        // 11-bit or 29-bit identifier, without flag bits
  bool extended = false;       // 29-bit identifier (J1939 always uses these)
  bool remote = false;         // remote transmission request
  bool error = false;          // an error frame reported by the controller
  std::uint8_t length = 0;     // 0..8 data bytes
  std::array<std::uint8_t, 8> data{};

  bool operator==(const CanFrame&) const = default;
};

class CanBus {
 public:
  virtual ~CanBus() = default;
  // Human-readable name for logs: "candump:/path/can.log", "socketcan:can0".
  virtual std::string name() const = 0;
  // Waits up to timeout_ns for the next frame.
  virtual ReadResult read(CanFrame& frame, platform::TimeNs timeout_ns) = 0;
};

}  // namespace retrace::drivers
