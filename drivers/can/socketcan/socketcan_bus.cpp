// SocketCAN raw sockets: options, error-frame decoding, receive with kernel timestamps, reconnects.
#include "drivers/can/socketcan/socketcan_bus.h"

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <ctime>
#include <optional>

#include <fmt/format.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <linux/errqueue.h>
#include <linux/net_tstamp.h>
#include <net/if.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

namespace retrace::drivers::socketcan {

using platform::make_error;
using platform::TimeNs;

namespace {

class KernelSockets final : public CanSocketProvider {
 public:
  platform::Result<int> open(const std::string& interface) override {
    if (interface.empty() || interface.size() >= IFNAMSIZ) {
      return make_error("interface name '{}' must be 1..{} characters", interface, IFNAMSIZ - 1);
    }
    const int fd = ::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
    if (fd < 0) {
      const int e = errno;
      if (e == EAFNOSUPPORT || e == EPROTONOSUPPORT) {
        return make_error("AF_CAN raw sockets are not available on this kernel ({}; modprobe can-raw)",
                          std::strerror(e));
      }
      return make_error("socket(PF_CAN): {}", std::strerror(e));
    }
    const unsigned index = ::if_nametoindex(interface.c_str());
    if (index == 0) {
      const int e = errno;
      ::close(fd);
      return make_error("no CAN interface '{}' ({})", interface, std::strerror(e));
    }
    sockaddr_can address{};
    address.can_family = AF_CAN;
    address.can_ifindex = static_cast<int>(index);
    if (::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0) {
      const int e = errno;
      ::close(fd);
      return make_error("bind to '{}': {}", interface, std::strerror(e));
    }
    return fd;
  }
  platform::Status set_filters(int fd, const std::vector<struct can_filter>& filters) override {
    // An empty list would mean "receive nothing"; no filters configured means receive everything,
    // which is the socket's default.
    if (filters.empty()) return {};
    if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters.data(),
                     static_cast<socklen_t>(filters.size() * sizeof(struct can_filter))) != 0) {
      return make_error("setsockopt(CAN_RAW_FILTER): {}", std::strerror(errno));
    }
    return {};
  }
  platform::Status set_error_mask(int fd, can_err_mask_t mask) override {
    if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &mask, sizeof(mask)) != 0) {
      return make_error("setsockopt(CAN_RAW_ERR_FILTER): {}", std::strerror(errno));
    }
    return {};
  }
};

TimeNs clock_ns(clockid_t clock) {
  timespec ts{};
  ::clock_gettime(clock, &ts);
  return static_cast<TimeNs>(ts.tv_sec) * platform::kNsPerSecond + ts.tv_nsec;
}

TimeNs timespec_ns(const timespec& ts) {
  return static_cast<TimeNs>(ts.tv_sec) * platform::kNsPerSecond + ts.tv_nsec;
}

// Software receive stamps are CLOCK_REALTIME; the pipeline runs on CLOCK_MONOTONIC. The offset
// between the two is read at every frame, so a clock step (NTP) moves it with the wall clock.
TimeNs realtime_to_monotonic(TimeNs realtime_ns, TimeNs mono_now) {
  const TimeNs offset = clock_ns(CLOCK_REALTIME) - mono_now;
  return std::min(realtime_ns - offset, mono_now);
}

const char* protocol_location(std::uint8_t location) {
  switch (location) {
    case CAN_ERR_PROT_LOC_SOF:
      return "start of frame";
    case CAN_ERR_PROT_LOC_ID28_21:
    case CAN_ERR_PROT_LOC_ID20_18:
    case CAN_ERR_PROT_LOC_ID17_13:
    case CAN_ERR_PROT_LOC_ID12_05:
    case CAN_ERR_PROT_LOC_ID04_00:
      return "identifier";
    case CAN_ERR_PROT_LOC_SRTR:
    case CAN_ERR_PROT_LOC_RTR:
      return "RTR bit";
    case CAN_ERR_PROT_LOC_IDE:
      return "identifier extension";
    case CAN_ERR_PROT_LOC_RES1:
    case CAN_ERR_PROT_LOC_RES0:
      return "reserved bit";
    case CAN_ERR_PROT_LOC_DLC:
      return "data length code";
    case CAN_ERR_PROT_LOC_DATA:
      return "data section";
    case CAN_ERR_PROT_LOC_CRC_SEQ:
    case CAN_ERR_PROT_LOC_CRC_DEL:
      return "CRC";
    case CAN_ERR_PROT_LOC_ACK:
    case CAN_ERR_PROT_LOC_ACK_DEL:
      return "ACK";
    case CAN_ERR_PROT_LOC_EOF:
      return "end of frame";
    case CAN_ERR_PROT_LOC_INTERM:
      return "intermission";
    default:
      return "unspecified location";
  }
}

// Appends the names of the bits of `value` that `names` lists.
template <std::size_t N>
void append_bits(std::string& out, std::uint8_t value,
                 const std::pair<std::uint8_t, const char*> (&names)[N]) {
  bool first = true;
  for (const auto& [bit, text] : names) {
    if ((value & bit) == 0) continue;
    out += first ? " " : ", ";
    out += text;
    first = false;
  }
  if (first) out += " unspecified";
}

}  // namespace

std::unique_ptr<CanSocketProvider> kernel_sockets() { return std::make_unique<KernelSockets>(); }

std::vector<struct can_filter> kernel_filters(const std::vector<Filter>& filters) {
  std::vector<struct can_filter> out;
  out.reserve(filters.size());
  for (const auto& f : filters) {
    struct can_filter k {};
    // CAN_EFF_FLAG in the mask makes the frame format part of the match, so a standard-id filter
    // never passes an extended frame with the same low bits; CAN_RTR_FLAG keeps remote requests out.
    k.can_id = (f.extended ? (f.id & CAN_EFF_MASK) | CAN_EFF_FLAG : f.id & CAN_SFF_MASK);
    k.can_mask = (f.extended ? f.mask & CAN_EFF_MASK : f.mask & CAN_SFF_MASK) | CAN_EFF_FLAG | CAN_RTR_FLAG;
    if (f.invert) k.can_id |= CAN_INV_FILTER;
    out.push_back(k);
  }
  return out;
}

struct can_frame to_kernel(const CanFrame& frame) {
  struct can_frame k {};
  k.can_id = frame.error      ? (frame.id & CAN_ERR_MASK) | CAN_ERR_FLAG
             : frame.extended ? (frame.id & CAN_EFF_MASK) | CAN_EFF_FLAG
                              : frame.id & CAN_SFF_MASK;
  if (frame.remote) k.can_id |= CAN_RTR_FLAG;
  k.len = frame.length;
  std::memcpy(k.data, frame.data.data(), 8);
  return k;
}

CanFrame from_kernel(const struct can_frame& k) {
  CanFrame frame;
  frame.error = (k.can_id & CAN_ERR_FLAG) != 0;
  frame.extended = !frame.error && (k.can_id & CAN_EFF_FLAG) != 0;
  frame.remote = !frame.error && (k.can_id & CAN_RTR_FLAG) != 0;
  frame.id = frame.error      ? k.can_id & CAN_ERR_MASK
             : frame.extended ? k.can_id & CAN_EFF_MASK
                              : k.can_id & CAN_SFF_MASK;
  frame.length = std::min<std::uint8_t>(k.len, 8);
  std::memcpy(frame.data.data(), k.data, 8);
  return frame;
}

ErrorFrameInfo describe_error_frame(const CanFrame& frame) {
  static constexpr std::pair<std::uint8_t, const char*> kController[] = {
      {CAN_ERR_CRTL_RX_OVERFLOW, "RX buffer overflow"}, {CAN_ERR_CRTL_TX_OVERFLOW, "TX buffer overflow"},
      {CAN_ERR_CRTL_RX_WARNING, "RX error warning"},    {CAN_ERR_CRTL_TX_WARNING, "TX error warning"},
      {CAN_ERR_CRTL_RX_PASSIVE, "RX error passive"},    {CAN_ERR_CRTL_TX_PASSIVE, "TX error passive"},
      {CAN_ERR_CRTL_ACTIVE, "back to error active"}};
  static constexpr std::pair<std::uint8_t, const char*> kProtocol[] = {
      {CAN_ERR_PROT_BIT, "bit error"},
      {CAN_ERR_PROT_FORM, "form error"},
      {CAN_ERR_PROT_STUFF, "bit stuffing error"},
      {CAN_ERR_PROT_BIT0, "cannot send dominant bit"},
      {CAN_ERR_PROT_BIT1, "cannot send recessive bit"},
      {CAN_ERR_PROT_OVERLOAD, "bus overload"},
      {CAN_ERR_PROT_ACTIVE, "active error announcement"},
      {CAN_ERR_PROT_TX, "on transmission"}};
  ErrorFrameInfo info;
  std::string& out = info.text;
  auto add = [&out](const std::string& part) { out += (out.empty() ? "" : "; ") + part; };
  const std::uint32_t cls = frame.id;
  if (cls & CAN_ERR_TX_TIMEOUT) add("TX timeout");
  if (cls & CAN_ERR_LOSTARB) add(fmt::format("lost arbitration at bit {}", frame.data[0]));
  if (cls & CAN_ERR_CRTL) {
    std::string part = "controller:";
    append_bits(part, frame.data[1], kController);
    add(part);
  }
  if (cls & CAN_ERR_PROT) {
    std::string part = "protocol:";
    append_bits(part, frame.data[2], kProtocol);
    part += fmt::format(" in the {}", protocol_location(frame.data[3]));
    add(part);
  }
  if (cls & CAN_ERR_TRX)
    add(fmt::format("transceiver fault (status 0x{:02X}: wiring or short)", frame.data[4]));
  if (cls & CAN_ERR_ACK) add("no ACK on transmission (no other node on the bus?)");
  if (cls & CAN_ERR_BUSOFF) {
    add("bus-off");
    info.bus_off = true;
  }
  if (cls & CAN_ERR_BUSERROR) add("bus error");
  if (cls & CAN_ERR_RESTARTED) {
    add("controller restarted");
    info.restarted = true;
  }
  if (cls & CAN_ERR_CNT) add(fmt::format("error counters TX {} RX {}", frame.data[6], frame.data[7]));
  if (out.empty()) out = fmt::format("error frame with class 0x{:X}", cls);
  return info;
}

platform::Status load_options(const platform::ConfigTable& table, SocketCanOptions& options) {
  if (auto s = table.reject_unknown(
          {"kind", "interface", "error_frames", "filters", "reconnect_initial_ms", "reconnect_max_ms"});
      !s) {
    return s;
  }
  if (auto s = table.get("interface", options.interface); !s) return s;
  if (options.interface.empty() || options.interface.size() >= IFNAMSIZ) {
    return make_error("{}: key '{}': expected an interface name of 1..{} characters",
                      table.where("interface"), table.path("interface"), IFNAMSIZ - 1);
  }
  if (auto s = table.get("error_frames", options.error_frames); !s) return s;
  if (auto s = device::load_backoff(table, options.reconnect); !s) return s;
  auto filters = table.tables("filters");
  if (!filters) return filters.error();
  options.filters.clear();
  for (const auto& t : *filters) {
    if (auto s = t.reject_unknown({"id", "mask", "extended", "invert"}); !s) return s;
    Filter f;
    std::int64_t id = 0;
    std::int64_t mask = -1;
    if (auto s = t.get("extended", f.extended); !s) return s;
    if (auto s = t.require("id", id); !s) return s;
    if (auto s = t.get("mask", mask); !s) return s;
    if (auto s = t.get("invert", f.invert); !s) return s;
    const std::int64_t limit = f.extended ? CAN_EFF_MASK : CAN_SFF_MASK;
    if (id < 0 || id > limit) {
      return make_error("{}: key '{}': expected an identifier 0..0x{:X}", t.where("id"), t.path("id"), limit);
    }
    if (mask > limit || mask < -1) {
      return make_error("{}: key '{}': expected a mask 0..0x{:X}", t.where("mask"), t.path("mask"), limit);
    }
    f.id = static_cast<std::uint32_t>(id);
    f.mask = static_cast<std::uint32_t>(mask < 0 ? limit : mask);
    options.filters.push_back(f);
  }
  return {};
}

SocketCanBus::SocketCanBus(const SocketCanOptions& options, std::unique_ptr<CanSocketProvider> provider)
    : options_(options), provider_(std::move(provider)), backoff_(options.reconnect) {}

SocketCanBus::~SocketCanBus() {
  if (fd_ >= 0) ::close(fd_);
}

platform::Result<std::unique_ptr<SocketCanBus>> SocketCanBus::open(
    const SocketCanOptions& options, std::unique_ptr<CanSocketProvider> provider) {
  std::unique_ptr<SocketCanBus> bus(new SocketCanBus(options, std::move(provider)));
  if (auto s = bus->reopen(); !s) return make_error("{}: {}", bus->name(), s.message());
  return bus;
}

platform::Status SocketCanBus::reopen() {
  auto fd = provider_->open(options_.interface);
  if (!fd) return fd.error();
  auto fail = [&](const platform::Status& s) {
    ::close(*fd);
    return s;
  };
  if (auto s = provider_->set_filters(*fd, kernel_filters(options_.filters)); !s) return fail(s);
  if (auto s = provider_->set_error_mask(*fd, options_.error_frames ? CAN_ERR_MASK : 0); !s) return fail(s);
  // Kernel receive timestamps: SO_TIMESTAMPING's software stamp, and SO_TIMESTAMPNS as well, which
  // makes the kernel stamp every packet even where SO_TIMESTAMPING alone delivers nothing (AF_UNIX,
  // some drivers). read() prefers the former. Neither is fatal: without both, read() uses its clock.
  const int stamping = SOF_TIMESTAMPING_RX_SOFTWARE | SOF_TIMESTAMPING_SOFTWARE;
  const int on = 1;
  (void)::setsockopt(*fd, SOL_SOCKET, SO_TIMESTAMPING, &stamping, sizeof(stamping));
  (void)::setsockopt(*fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof(on));
  fd_ = *fd;
  device::report_opened(ever_opened_, counters_.reconnects, "can.socketcan", name());
  return {};
}

ReadResult SocketCanBus::disconnect(std::string message) {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  return device::report_lost(backoff_, counters_.disconnects, "can.socketcan", std::move(message));
}

ReadResult SocketCanBus::read(CanFrame& frame, TimeNs timeout_ns) {
  if (fd_ < 0) {
    if (auto r = device::reconnect(backoff_, name(), timeout_ns, [this] { return reopen(); })) return *r;
  }
  pollfd pfd{fd_, POLLIN, 0};
  const int timeout_ms = timeout_ns < 0
                             ? -1
                             : static_cast<int>(std::min<TimeNs>(
                                   (timeout_ns + platform::kNsPerMs - 1) / platform::kNsPerMs, 1 << 30));
  const int ready = ::poll(&pfd, 1, timeout_ms);
  if (ready < 0) {
    if (errno == EINTR) return {ReadStatus::kTimeout, {}};
    return disconnect(fmt::format("{}: poll: {}", name(), std::strerror(errno)));
  }
  if (ready == 0) return {ReadStatus::kTimeout, {}};

  struct can_frame record {};
  alignas(cmsghdr) char control[CMSG_SPACE(sizeof(scm_timestamping)) + CMSG_SPACE(sizeof(timespec))];
  iovec iov{&record, sizeof(record)};
  msghdr msg{};
  msg.msg_iov = &iov;
  msg.msg_iovlen = 1;
  msg.msg_control = control;
  msg.msg_controllen = sizeof(control);
  const ssize_t n = ::recvmsg(fd_, &msg, MSG_DONTWAIT);
  const TimeNs mono_now = platform::now_ns();
  if (n < 0) {
    if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return {ReadStatus::kTimeout, {}};
    return disconnect(fmt::format("{}: receive failed: {}", name(), std::strerror(errno)));
  }
  if (n == 0) {  // orderly shutdown of the peer: only a socketpair test does this
    return disconnect(fmt::format("{}: the socket was closed (interface gone)", name()));
  }
  if (static_cast<std::size_t>(n) != sizeof(record) || (msg.msg_flags & MSG_TRUNC) != 0 || record.len > 8) {
    ++counters_.malformed;
    return {ReadStatus::kError,
            fmt::format("{}: dropped a record of {} bytes{} (expected a {}-byte classic CAN "
                        "frame; CAN FD is not supported)",
                        name(), n, (msg.msg_flags & MSG_TRUNC) != 0 ? " or more" : "", sizeof(record))};
  }
  std::optional<TimeNs> stamp;
  for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c)) {
    if (c->cmsg_level != SOL_SOCKET) continue;
    if (c->cmsg_type == SO_TIMESTAMPING && c->cmsg_len >= CMSG_LEN(sizeof(scm_timestamping))) {
      scm_timestamping ts{};
      std::memcpy(&ts, CMSG_DATA(c), sizeof(ts));
      if (ts.ts[0].tv_sec != 0 || ts.ts[0].tv_nsec != 0) stamp = timespec_ns(ts.ts[0]);
    } else if (c->cmsg_type == SO_TIMESTAMPNS && !stamp && c->cmsg_len >= CMSG_LEN(sizeof(timespec))) {
      timespec ts{};
      std::memcpy(&ts, CMSG_DATA(c), sizeof(ts));
      stamp = timespec_ns(ts);
    }
  }
  frame = from_kernel(record);
  if (stamp) {
    frame.t_ns = realtime_to_monotonic(*stamp, mono_now);
  } else {
    frame.t_ns = mono_now;
    ++counters_.untimestamped;
  }
  if (!frame.error) {
    ++counters_.frames;
    return {ReadStatus::kOk, {}};
  }
  ++counters_.error_frames;
  const ErrorFrameInfo info = describe_error_frame(frame);
  if (info.bus_off) {
    ++counters_.bus_off;
    return disconnect(fmt::format("{}: error frame: {}", name(), info.text));
  }
  return {ReadStatus::kError, fmt::format("{}: error frame: {}", name(), info.text)};
}

}  // namespace retrace::drivers::socketcan
