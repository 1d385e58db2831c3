// SLCAN over a serial port: termios set-up, the command handshake, frame reception, reconnects.
#include "drivers/can/slcan/slcan_bus.h"

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstring>
#include <utility>

#include <fcntl.h>
#include <fmt/format.h>
#include <poll.h>
#include <termios.h>
#include <unistd.h>

#include "drivers/can/slcan/slcan.h"

namespace retrace::drivers::slcan {

using platform::make_error;
using platform::TimeNs;

namespace {

// The longest valid message: 'T' + 8 id + 1 length + 16 data + 4 timestamp.
constexpr std::size_t kMaxMessage = 30;

std::optional<speed_t> baud_constant(int baud) {
  static constexpr std::array<std::pair<int, speed_t>, 14> kBauds = {{{9600, B9600},
                                                                      {19200, B19200},
                                                                      {38400, B38400},
                                                                      {57600, B57600},
                                                                      {115200, B115200},
                                                                      {230400, B230400},
                                                                      {460800, B460800},
                                                                      {500000, B500000},
                                                                      {576000, B576000},
                                                                      {921600, B921600},
                                                                      {1000000, B1000000},
                                                                      {1500000, B1500000},
                                                                      {2000000, B2000000},
                                                                      {3000000, B3000000}}};
  for (const auto& [value, constant] : kBauds) {
    if (value == baud) return constant;
  }
  return std::nullopt;
}

int poll_ms(TimeNs timeout_ns) {
  if (timeout_ns < 0) return -1;
  return static_cast<int>(
      std::min<TimeNs>((timeout_ns + platform::kNsPerMs - 1) / platform::kNsPerMs, 1 << 30));
}

}  // namespace

platform::Status load_options(const platform::ConfigTable& table, SlcanOptions& options) {
  if (auto s = table.reject_unknown({"kind", "device", "baud", "bitrate", "timestamps", "listen_only",
                                     "command_timeout_ms", "reconnect_initial_ms", "reconnect_max_ms"});
      !s) {
    return s;
  }
  if (auto s = table.get("device", options.device); !s) return s;
  if (auto s = table.get("baud", options.baud); !s) return s;
  if (auto s = table.get("bitrate", options.bitrate); !s) return s;
  if (auto s = table.get("timestamps", options.timestamps); !s) return s;
  if (auto s = table.get("listen_only", options.listen_only); !s) return s;
  double command_ms = platform::ns_to_ms(options.command_timeout_ns);
  if (auto s = table.get("command_timeout_ms", command_ms); !s) return s;
  if (auto s = device::load_backoff(table, options.reconnect); !s) return s;
  if (options.device.empty()) {
    return make_error("{}: key '{}': expected a serial device path", table.where("device"),
                      table.path("device"));
  }
  if (!baud_constant(options.baud)) {
    return make_error("{}: key '{}': {} is not a supported baud rate (9600 .. 3000000)", table.where("baud"),
                      table.path("baud"), options.baud);
  }
  if (auto c = bitrate_command(options.bitrate); !c) {
    return make_error("{}: key '{}': {}", table.where("bitrate"), table.path("bitrate"), c.message());
  }
  if (command_ms <= 0) {
    return make_error("{}: key '{}': expected a positive time in milliseconds",
                      table.where("command_timeout_ms"), table.path("command_timeout_ms"));
  }
  options.command_timeout_ns = static_cast<TimeNs>(command_ms * 1e6);
  return {};
}

SlcanBus::SlcanBus(const SlcanOptions& options) : options_(options), backoff_(options.reconnect) {
  rx_.reserve(4096);
  message_.reserve(kMaxMessage);
}

SlcanBus::~SlcanBus() {
  if (fd_ >= 0) {
    // Leave the adapter closed so it does not fill its buffer while nobody reads.
    (void)::write(fd_, "C\r", 2);
    ::close(fd_);
  }
}

platform::Result<std::unique_ptr<SlcanBus>> SlcanBus::open(const SlcanOptions& options) {
  if (!baud_constant(options.baud)) return make_error("slcan: unsupported baud rate {}", options.baud);
  if (auto c = bitrate_command(options.bitrate); !c) return make_error("slcan: {}", c.message());
  std::unique_ptr<SlcanBus> bus(new SlcanBus(options));
  if (auto s = bus->reopen(); !s) return make_error("{}: {}", bus->name(), s.message());
  return bus;
}

platform::Status SlcanBus::reopen() {
  const int fd = ::open(options_.device.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return make_error("cannot open the serial port: {}", std::strerror(errno));
  termios tio{};
  if (::tcgetattr(fd, &tio) != 0) {
    const int e = errno;
    ::close(fd);
    return make_error("not a serial port (tcgetattr: {})", std::strerror(e));
  }
  ::cfmakeraw(&tio);
  tio.c_cflag |= CLOCAL | CREAD;
  tio.c_cc[VMIN] = 0;
  tio.c_cc[VTIME] = 0;
  const speed_t speed = *baud_constant(options_.baud);
  ::cfsetispeed(&tio, speed);
  ::cfsetospeed(&tio, speed);
  if (::tcsetattr(fd, TCSANOW, &tio) != 0) {
    const int e = errno;
    ::close(fd);
    return make_error("cannot set raw mode at {} baud: {}", options_.baud, std::strerror(e));
  }
  ::tcflush(fd, TCIOFLUSH);
  fd_ = fd;
  rx_.clear();
  if (auto s = configure(); !s) {
    ::close(fd_);
    fd_ = -1;
    return s;
  }
  unwrapped_ms_ = -1;
  clock_.reset();
  device::report_opened(ever_opened_, counters_.reconnects, "can.slcan", name());
  return {};
}

platform::Status SlcanBus::configure() {
  // An empty command first ends whatever half-typed command an earlier session left behind; "C"
  // closes a channel left open. Adapters differ in answering either, so refusal or silence is fine.
  if (auto s = command("", true); !s) return s;
  if (auto s = command("C", true); !s) return s;
  if (auto s = command(*bitrate_command(options_.bitrate)); !s) return s;
  if (auto s = command(options_.timestamps ? "Z1" : "Z0"); !s) return s;
  return command(options_.listen_only ? "L" : "O");
}

platform::Status SlcanBus::command(const std::string& text, bool optional) {
  const std::string line = text + "\r";
  std::size_t done = 0;
  while (done < line.size()) {
    const ssize_t n = ::write(fd_, line.data() + done, line.size() - done);
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) continue;
    if (n < 0) return make_error("writing command '{}': {}", text, std::strerror(errno));
    done += static_cast<std::size_t>(n);
  }
  const TimeNs deadline = platform::now_ns() + options_.command_timeout_ns;
  std::string message;
  char terminator = 0;
  for (;;) {
    while (next_message(message, terminator)) {
      // Frames still arriving from an open channel are not the answer; skip them.
      if (!message.empty() && std::string_view("tTrRzZF").find(message[0]) != std::string_view::npos)
        continue;
      if (terminator == '\a') {
        if (optional) return {};
        return make_error("the adapter refused command '{}' (answered BEL)", text);
      }
      return {};
    }
    const TimeNs left = deadline - platform::now_ns();
    if (left <= 0) {
      if (optional) return {};
      return make_error("no answer to command '{}' within {} ms", text,
                        platform::ns_to_ms(options_.command_timeout_ns));
    }
    pollfd pfd{fd_, POLLIN, 0};
    if (::poll(&pfd, 1, poll_ms(left)) <= 0) continue;
    char buffer[256];
    const ssize_t n = ::read(fd_, buffer, sizeof(buffer));
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) continue;
    if (n <= 0)
      return make_error("the port failed during command '{}': {}", text,
                        n < 0 ? std::strerror(errno) : "hang-up");
    rx_.append(buffer, static_cast<std::size_t>(n));
  }
}

bool SlcanBus::next_message(std::string& message, char& terminator) {
  const auto end = rx_.find_first_of("\r\a");
  if (end == std::string::npos) {
    // A run of bytes this long without a terminator is noise; drop it so rx_ stays bounded.
    if (rx_.size() > 4 * kMaxMessage) {
      rx_.clear();
      ++counters_.malformed;
    }
    return false;
  }
  message.assign(rx_, 0, end);
  terminator = rx_[end];
  rx_.erase(0, end + 1);
  return true;
}

ReadResult SlcanBus::disconnect(std::string message) {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  return device::report_lost(backoff_, counters_.disconnects, "can.slcan", std::move(message));
}

ReadResult SlcanBus::fill(TimeNs timeout_ns) {
  pollfd pfd{fd_, POLLIN, 0};
  const int ready = ::poll(&pfd, 1, poll_ms(timeout_ns));
  if (ready < 0 && errno != EINTR)
    return disconnect(fmt::format("{}: poll: {}", name(), std::strerror(errno)));
  if (ready <= 0) return {ReadStatus::kTimeout, {}};
  char buffer[512];
  const ssize_t n = ::read(fd_, buffer, sizeof(buffer));
  if (n < 0 && (errno == EAGAIN || errno == EINTR)) return {ReadStatus::kTimeout, {}};
  if (n <= 0) {
    return disconnect(
        fmt::format("{}: the serial port {} (adapter unplugged?)", name(),
                    n < 0 ? fmt::format("failed: {}", std::strerror(errno)) : std::string("hung up")));
  }
  rx_.append(buffer, static_cast<std::size_t>(n));
  return {ReadStatus::kOk, {}};
}

TimeNs SlcanBus::stamp(std::uint16_t device_ms, TimeNs host_ns) {
  // After a minute of silence the number of wraps is unknown: start the mapping afresh.
  if (unwrapped_ms_ < 0 || host_ns - last_host_ns_ > 55 * platform::kNsPerSecond) {
    unwrapped_ms_ = device_ms;
    clock_.reset();
  } else {
    const std::int64_t previous = unwrapped_ms_ % kTimestampWrapMs;
    std::int64_t step = device_ms - previous;
    if (step < 0) step += kTimestampWrapMs;
    unwrapped_ms_ += step;
  }
  last_host_ns_ = host_ns;
  return clock_.map(unwrapped_ms_ * platform::kNsPerMs, host_ns);
}

ReadResult SlcanBus::read(CanFrame& frame, TimeNs timeout_ns) {
  if (fd_ < 0) {
    if (auto r = device::reconnect(backoff_, name(), timeout_ns, [this] { return reopen(); })) return *r;
  }
  const TimeNs start = platform::now_ns();
  char terminator = 0;
  for (;;) {
    while (next_message(message_, terminator)) {
      const TimeNs now = platform::now_ns();
      if (terminator == '\a') {
        ++counters_.adapter_errors;
        return {ReadStatus::kError, fmt::format("{}: the adapter signalled an error (BEL)", name())};
      }
      // Empty lines and transmit acknowledgements carry no frame.
      if (message_.empty() || message_[0] == 'z' || message_[0] == 'Z') continue;
      auto received = parse_frame(message_);
      if (!received) {
        ++counters_.malformed;
        return {ReadStatus::kError, fmt::format("{}: dropped a message: {}", name(), received.message())};
      }
      frame = received->frame;
      frame.t_ns = received->timestamp_ms ? stamp(*received->timestamp_ms, now) : now;
      ++counters_.frames;
      return {ReadStatus::kOk, {}};
    }
    TimeNs left = -1;
    if (timeout_ns >= 0) {
      left = timeout_ns - (platform::now_ns() - start);
      if (left < 0) return {ReadStatus::kTimeout, {}};
    }
    const ReadResult filled = fill(left);
    if (filled.status == ReadStatus::kError) return filled;
    if (filled.status == ReadStatus::kTimeout && timeout_ns >= 0 &&
        platform::now_ns() - start >= timeout_ns) {
      return filled;
    }
  }
}

}  // namespace retrace::drivers::slcan
