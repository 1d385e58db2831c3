// SlcanBus: a CanBus on an SLCAN adapter (slcan.h) behind a serial port: a USB CDC-ACM device
// (/dev/ttyACM0, /dev/serial/by-id/...) or a real UART. open() puts the port in raw mode at the
// configured baud rate, closes the channel (in case a previous run left it open), sets the CAN bit
// rate and timestamps and opens the channel, checking every answer: a BEL names the refused command.
//
// Timestamps: with `timestamps` on, the adapter's millisecond stamps (which wrap every minute) are
// unwrapped and mapped onto the pipeline clock by device::ClockMapper, which removes the serial
// latency jitter; without them a frame gets the time read() saw its '\r'.
//
// Faults: a malformed message (line noise, a lost byte) is dropped, counted and returned as kError
// naming it; a BEL from the adapter (its error signal, e.g. a full buffer) likewise. A port that
// fails or hangs up (adapter unplugged: read() fails with EIO or returns end-of-file) is closed and
// reopened with backoff, running the set-up commands again.
//
// Thread-safety: read() from one thread; name() and counters() from any after it.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "drivers/can/can_bus.h"
#include "drivers/device/reconnect.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::slcan {

struct SlcanOptions {
  std::string device = "/dev/ttyACM0";
  int baud = 115200;         // of the serial line; USB CDC adapters ignore it
  int bitrate = 250000;      // CAN bit rate (J1939: 250 kbit/s)
  bool timestamps = true;    // ask for adapter timestamps (Z1)
  bool listen_only = false;  // open with 'L': never acknowledge or send on the bus
  platform::TimeNs command_timeout_ns = 500 * platform::kNsPerMs;
  device::BackoffOptions reconnect;
};

// Reads a [can.*] table of an SLCAN adapter: device, baud, bitrate, timestamps, listen_only,
// command_timeout_ms, reconnect_initial_ms, reconnect_max_ms.
platform::Status load_options(const platform::ConfigTable& table, SlcanOptions& options);

struct SlcanCounters {
  std::uint64_t frames = 0;
  std::uint64_t malformed = 0;       // messages that did not parse (dropped)
  std::uint64_t adapter_errors = 0;  // BEL received outside a command
  std::uint64_t disconnects = 0;
  std::uint64_t reconnects = 0;
};

class SlcanBus final : public CanBus {
 public:
  static platform::Result<std::unique_ptr<SlcanBus>> open(const SlcanOptions& options);
  ~SlcanBus() override;

  std::string name() const override { return "slcan:" + options_.device; }
  ReadResult read(CanFrame& frame, platform::TimeNs timeout_ns) override;

  bool connected() const { return fd_ >= 0; }
  const SlcanCounters& counters() const { return counters_; }

 private:
  explicit SlcanBus(const SlcanOptions& options);
  platform::Status reopen();
  platform::Status configure();
  // Sends a command and waits for its answer; `optional`: a BEL or no answer is not an error.
  platform::Status command(const std::string& text, bool optional = false);
  ReadResult disconnect(std::string message);
  // Reads what the port has, waiting up to timeout_ns for the first byte. kOk when bytes were
  // appended to rx_, kTimeout, or kError after a disconnect.
  ReadResult fill(platform::TimeNs timeout_ns);
  // Takes the next complete message out of rx_ (without its terminator); terminator '\r' or '\a'.
  bool next_message(std::string& message, char& terminator);
  platform::TimeNs stamp(std::uint16_t device_ms, platform::TimeNs host_ns);

  SlcanOptions options_;
  device::Backoff backoff_;
  device::ClockMapper clock_;
  int fd_ = -1;
  bool ever_opened_ = false;
  std::string rx_;
  std::string message_;
  std::int64_t unwrapped_ms_ = -1;  // last adapter stamp, unwrapped
  platform::TimeNs last_host_ns_ = 0;
  SlcanCounters counters_;
};

}  // namespace retrace::drivers::slcan
