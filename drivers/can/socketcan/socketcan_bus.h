// SocketCanBus: a CanBus on a Linux SocketCAN raw socket (CAN_RAW), for on-board controllers and
// USB adapters with a kernel driver (PEAK, Kvaser, gs_usb/CANable).
//
//   * filters: CAN_RAW_FILTER from the configured id/mask pairs (empty: every frame);
//   * timestamps: the kernel's receive time (SO_TIMESTAMPING software stamps, else SO_TIMESTAMPNS;
//     both CLOCK_REALTIME) mapped onto the pipeline's monotonic clock; a frame
//     without one gets the time read() saw it (counted);
//   * error frames (CAN_RAW_ERR_FILTER = all classes): read() returns kError with the fault decoded
//     to text ("bus-off", "controller: RX buffer overflow", "protocol: bit stuffing error in the data
//     section", ...) and the frame (error = true) filled in;
//   * bus-off, or the interface going away (ENETDOWN, ENODEV, a hang-up): reported as kError, the
//     socket is closed and reopened with exponential backoff on later read() calls; frames resume
//     when the controller is restarted (the interface's restart-ms, or `ip link set canX type can
//     restart`), which arrives as a "controller restarted" error frame.
//
// The kernel side sits behind CanSocketProvider (open + the CAN_RAW options); reading is plain
// poll()/recvmsg() on the descriptor, so a test plays the kernel through a socketpair(AF_UNIX,
// SOCK_SEQPACKET) carrying struct can_frame records.
//
// Thread-safety: read() from one thread (the CAN thread); name() and counters() from any after it.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <linux/can.h>

#include "drivers/can/can_bus.h"
#include "drivers/device/reconnect.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::socketcan {

struct Filter {
  std::uint32_t id = 0;
  std::uint32_t mask = 0x7FF;  // bits of id that must match
  bool extended = false;       // match 29-bit identifiers (else 11-bit ones only)
  bool invert = false;         // pass frames that do NOT match
};

struct SocketCanOptions {
  std::string interface = "can0";
  std::vector<Filter> filters;  // empty: receive every data frame
  bool error_frames = true;     // ask the kernel for error frames (all error classes)
  device::BackoffOptions reconnect;
};

// Reads a [can.*] table (its `kind` is open_devices'): interface, error_frames, filters = [{id, mask, extended, invert}, ...],
// reconnect_initial_ms, reconnect_max_ms. Errors name the file, line and key.
platform::Status load_options(const platform::ConfigTable& table, SocketCanOptions& options);

class CanSocketProvider {
 public:
  virtual ~CanSocketProvider() = default;
  // A non-blocking raw CAN socket bound to `interface`; the caller owns the descriptor.
  virtual platform::Result<int> open(const std::string& interface) = 0;
  virtual platform::Status set_filters(int fd, const std::vector<struct can_filter>& filters) = 0;
  virtual platform::Status set_error_mask(int fd, can_err_mask_t mask) = 0;
};

// The real kernel: PF_CAN sockets. open() fails with a clear message where AF_CAN is missing.
std::unique_ptr<CanSocketProvider> kernel_sockets();

// The kernel's filter records for `filters` (CAN_EFF_FLAG / CAN_INV_FILTER set as needed).
std::vector<struct can_filter> kernel_filters(const std::vector<Filter>& filters);
// Conversions between the kernel's struct can_frame and CanFrame (t_ns untouched / not set).
struct can_frame to_kernel(const CanFrame& frame);
CanFrame from_kernel(const struct can_frame& frame);

struct ErrorFrameInfo {
  bool bus_off = false;
  bool restarted = false;
  std::string text;  // every fault class the frame reports, "; "-separated
};
// Decodes an error frame (CanFrame::error; the id carries the CAN_ERR_* class bits).
ErrorFrameInfo describe_error_frame(const CanFrame& frame);

struct SocketCanCounters {
  std::uint64_t frames = 0;  // data and remote frames delivered
  std::uint64_t error_frames = 0;
  std::uint64_t bus_off = 0;
  std::uint64_t disconnects = 0;    // bus-off or the socket failing, each followed by reconnects
  std::uint64_t reconnects = 0;     // successful reopen()s after a disconnect
  std::uint64_t untimestamped = 0;  // frames without a kernel timestamp
  std::uint64_t malformed = 0;      // records of the wrong size (CAN FD) or bad length
};

class SocketCanBus final : public CanBus {
 public:
  // Opens the socket now; a failure here is returned (a configured bus that cannot open at start is
  // a configuration error); later failures are reconnected.
  static platform::Result<std::unique_ptr<SocketCanBus>> open(const SocketCanOptions& options,
                                                              std::unique_ptr<CanSocketProvider> provider);
  ~SocketCanBus() override;

  std::string name() const override { return "socketcan:" + options_.interface; }
  ReadResult read(CanFrame& frame, platform::TimeNs timeout_ns) override;

  bool connected() const { return fd_ >= 0; }
  const SocketCanCounters& counters() const { return counters_; }

 private:
  SocketCanBus(const SocketCanOptions& options, std::unique_ptr<CanSocketProvider> provider);
  platform::Status reopen();
  // Closes the socket after a fault; read() reconnects with backoff.
  ReadResult disconnect(std::string message);

  SocketCanOptions options_;
  std::unique_ptr<CanSocketProvider> provider_;
  device::Backoff backoff_;
  int fd_ = -1;
  bool ever_opened_ = false;
  SocketCanCounters counters_;
};

}  // namespace retrace::drivers::socketcan
