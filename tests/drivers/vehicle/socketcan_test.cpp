// SocketCanBus against a socketpair(AF_UNIX, SOCK_SEQPACKET) playing the kernel's CAN_RAW socket:
// frames and timestamps, the filters and error mask handed to the kernel, error frames, bus-off and
// hang-ups with reconnects; and against vcan0 where AF_CAN exists.
#include <deque>
#include <memory>

#include <gtest/gtest.h>
#include <linux/can/error.h>
#include <sys/socket.h>
#include <unistd.h>

#include "drivers/can/socketcan/socketcan_bus.h"
#include "platform/config.h"

namespace retrace::drivers::socketcan {
namespace {

using platform::kNsPerMs;

// What the test keeps of each socket it handed out: the kernel end, and what was configured.
struct FakeKernel {
  std::deque<int> peers;  // test ends of the socketpairs, newest last
  std::vector<struct can_filter> filters;
  can_err_mask_t error_mask = 0;
  int opens = 0;
  int fail_next_opens = 0;  // open() fails this many times (interface still down)

  ~FakeKernel() {
    for (int fd : peers) ::close(fd);
  }
  int peer() const { return peers.back(); }
  void send(const CanFrame& frame) const {
    const struct can_frame k = to_kernel(frame);
    ASSERT_EQ(::send(peer(), &k, sizeof(k), 0), static_cast<ssize_t>(sizeof(k)));
  }
};

class FakeProvider final : public CanSocketProvider {
 public:
  explicit FakeProvider(FakeKernel& kernel) : kernel_(kernel) {}
  platform::Result<int> open(const std::string& interface) override {
    ++kernel_.opens;
    if (kernel_.fail_next_opens > 0) {
      --kernel_.fail_next_opens;
      return platform::make_error("no CAN interface '{}' (No such device)", interface);
    }
    int sv[2];
    if (::socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_NONBLOCK | SOCK_CLOEXEC, 0, sv) != 0) {
      return platform::make_error("socketpair failed");
    }
    kernel_.peers.push_back(sv[1]);
    return sv[0];
  }
  platform::Status set_filters(int, const std::vector<struct can_filter>& filters) override {
    kernel_.filters = filters;
    return {};
  }
  platform::Status set_error_mask(int, can_err_mask_t mask) override {
    kernel_.error_mask = mask;
    return {};
  }

 private:
  FakeKernel& kernel_;
};

SocketCanOptions fast_reconnect() {
  SocketCanOptions options;
  options.interface = "can1";
  options.reconnect.initial_ns = 5 * kNsPerMs;
  options.reconnect.max_ns = 20 * kNsPerMs;
  return options;
}

std::unique_ptr<SocketCanBus> open_bus(FakeKernel& kernel,
                                       const SocketCanOptions& options = fast_reconnect()) {
  auto bus = SocketCanBus::open(options, std::make_unique<FakeProvider>(kernel));
  EXPECT_TRUE(bus) << bus.message();
  return bus ? std::move(bus).value() : nullptr;
}

CanFrame data_frame(std::uint32_t id, bool extended, std::initializer_list<std::uint8_t> bytes) {
  CanFrame f;
  f.id = id;
  f.extended = extended;
  f.length = static_cast<std::uint8_t>(bytes.size());
  std::copy(bytes.begin(), bytes.end(), f.data.begin());
  return f;
}

CanFrame error_frame(std::uint32_t classes, std::array<std::uint8_t, 8> data = {}) {
  CanFrame f;
  f.error = true;
  f.id = classes;
  f.length = CAN_ERR_DLC;
  f.data = data;
  return f;
}

// Reads until something other than a timeout comes, for at most `budget`.
ReadResult read_next(SocketCanBus& bus, CanFrame& frame, platform::TimeNs budget = 2000 * kNsPerMs) {
  const auto deadline = platform::now_ns() + budget;
  ReadResult r;
  do {
    r = bus.read(frame, 50 * kNsPerMs);
  } while (r.status == ReadStatus::kTimeout && platform::now_ns() < deadline);
  return r;
}

TEST(SocketCan, DeliversFramesWithKernelTimestampsOnThePipelineClock) {
  FakeKernel kernel;
  auto bus = open_bus(kernel);
  ASSERT_TRUE(bus);
  const std::vector<CanFrame> sent = {
      data_frame(0x123, false, {1, 2, 3}),
      data_frame(0x18FEF100, true, {0xFF, 0x00, 0x19, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF}), [] {
        CanFrame r = data_frame(0x7FF, false, {});
        r.remote = true;
        r.length = 2;
        return r;
      }()};
  for (const auto& f : sent) {
    const auto before = platform::now_ns();
    kernel.send(f);
    CanFrame got;
    ASSERT_EQ(read_next(*bus, got).status, ReadStatus::kOk);
    const auto after = platform::now_ns();
    CanFrame expected = f;
    expected.t_ns = got.t_ns;
    EXPECT_EQ(got, expected);
    // The kernel stamped the record when it was sent: on the monotonic clock it lies between the
    // send and the return of read() (a few microseconds of realtime/monotonic sampling slack).
    EXPECT_GE(got.t_ns, before - kNsPerMs);
    EXPECT_LE(got.t_ns, after);
  }
  EXPECT_EQ(bus->counters().frames, 3u);
  EXPECT_EQ(bus->counters().untimestamped, 0u);
}

TEST(SocketCan, TimesOutWhenTheBusIsSilent) {
  FakeKernel kernel;
  auto bus = open_bus(kernel);
  ASSERT_TRUE(bus);
  CanFrame frame;
  EXPECT_EQ(bus->read(frame, 20 * kNsPerMs).status, ReadStatus::kTimeout);
  EXPECT_TRUE(bus->connected());
}

TEST(SocketCan, HandsFiltersAndTheErrorMaskToTheKernel) {
  FakeKernel kernel;
  SocketCanOptions options = fast_reconnect();
  options.filters = {
      {0x123, 0x7FF, false, false}, {0x00FEF100, 0x00FFFF00, true, false}, {0x100, 0x700, false, true}};
  auto bus = open_bus(kernel, options);
  ASSERT_TRUE(bus);
  ASSERT_EQ(kernel.filters.size(), 3u);
  EXPECT_EQ(kernel.filters[0].can_id, 0x123u);
  EXPECT_EQ(kernel.filters[0].can_mask, 0x7FFu | CAN_EFF_FLAG | CAN_RTR_FLAG);
  EXPECT_EQ(kernel.filters[1].can_id, 0x00FEF100u | CAN_EFF_FLAG);
  EXPECT_EQ(kernel.filters[1].can_mask, 0x00FFFF00u | CAN_EFF_FLAG | CAN_RTR_FLAG);
  EXPECT_EQ(kernel.filters[2].can_id, 0x100u | CAN_INV_FILTER);
  EXPECT_EQ(kernel.error_mask, CAN_ERR_MASK);

  FakeKernel quiet;
  options.error_frames = false;
  auto no_errors = open_bus(quiet, options);
  ASSERT_TRUE(no_errors);
  EXPECT_EQ(quiet.error_mask, 0u);
}

TEST(SocketCan, DecodesErrorFramesAndKeepsReading) {
  FakeKernel kernel;
  auto bus = open_bus(kernel);
  ASSERT_TRUE(bus);
  kernel.send(
      error_frame(CAN_ERR_CRTL, {0, CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_RX_OVERFLOW, 0, 0, 0, 0, 0, 0}));
  kernel.send(error_frame(CAN_ERR_PROT | CAN_ERR_BUSERROR,
                          {0, 0, CAN_ERR_PROT_STUFF, CAN_ERR_PROT_LOC_DATA, 0, 0, 0, 0}));
  kernel.send(data_frame(0x321, false, {9}));
  CanFrame got;
  ReadResult r = read_next(*bus, got);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_TRUE(got.error);
  EXPECT_NE(r.message.find("RX buffer overflow"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("RX error passive"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("socketcan:can1"), std::string::npos) << r.message;
  r = read_next(*bus, got);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("bit stuffing error in the data section"), std::string::npos) << r.message;
  EXPECT_TRUE(bus->connected());
  ASSERT_EQ(read_next(*bus, got).status, ReadStatus::kOk);
  EXPECT_EQ(got.id, 0x321u);
  EXPECT_EQ(bus->counters().error_frames, 2u);
}

TEST(SocketCan, BusOffIsReportedAndTheSocketReopenedWithBackoff) {
  FakeKernel kernel;
  auto bus = open_bus(kernel);
  ASSERT_TRUE(bus);
  kernel.send(error_frame(CAN_ERR_BUSOFF));
  CanFrame got;
  ReadResult r = read_next(*bus, got);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("bus-off"), std::string::npos) << r.message;
  EXPECT_FALSE(bus->connected());
  EXPECT_EQ(bus->counters().bus_off, 1u);

  // The interface stays down for two attempts, then comes back.
  kernel.fail_next_opens = 2;
  int failures = 0;
  const auto deadline = platform::now_ns() + 2000 * kNsPerMs;
  while (!bus->connected() && platform::now_ns() < deadline) {
    r = bus->read(got, 10 * kNsPerMs);
    if (r.status == ReadStatus::kError) {
      ++failures;
      EXPECT_NE(r.message.find("reconnect attempt"), std::string::npos) << r.message;
    }
  }
  ASSERT_TRUE(bus->connected());
  EXPECT_EQ(failures, 2);
  EXPECT_EQ(kernel.opens, 4);
  kernel.send(error_frame(CAN_ERR_RESTARTED));
  kernel.send(data_frame(0x42, false, {1}));
  r = read_next(*bus, got);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("controller restarted"), std::string::npos) << r.message;
  ASSERT_EQ(read_next(*bus, got).status, ReadStatus::kOk);
  EXPECT_EQ(got.id, 0x42u);
  EXPECT_EQ(bus->counters().reconnects, 1u);
  EXPECT_EQ(bus->counters().disconnects, 1u);
}

TEST(SocketCan, AHangUpReconnects) {
  FakeKernel kernel;
  auto bus = open_bus(kernel);
  ASSERT_TRUE(bus);
  ::close(kernel.peers.back());
  kernel.peers.pop_back();
  CanFrame got;
  ReadResult r = read_next(*bus, got);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("reconnecting"), std::string::npos) << r.message;
  const auto deadline = platform::now_ns() + 2000 * kNsPerMs;
  while (!bus->connected() && platform::now_ns() < deadline) (void)bus->read(got, 10 * kNsPerMs);
  ASSERT_TRUE(bus->connected());
  kernel.send(data_frame(0x7, false, {}));
  ASSERT_EQ(read_next(*bus, got).status, ReadStatus::kOk);
  EXPECT_EQ(got.id, 0x7u);
}

TEST(SocketCan, DropsRecordsOfTheWrongSize) {
  FakeKernel kernel;
  auto bus = open_bus(kernel);
  ASSERT_TRUE(bus);
  const std::array<std::uint8_t, 72> canfd{};  // struct canfd_frame
  ASSERT_EQ(::send(kernel.peer(), canfd.data(), canfd.size(), 0), 72);
  CanFrame got;
  const ReadResult r = read_next(*bus, got);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("CAN FD is not supported"), std::string::npos) << r.message;
  EXPECT_EQ(bus->counters().malformed, 1u);
  EXPECT_TRUE(bus->connected());
}

TEST(SocketCan, ErrorFrameTextNamesEveryClass) {
  const auto info =
      describe_error_frame(error_frame(CAN_ERR_LOSTARB | CAN_ERR_ACK | CAN_ERR_TRX | CAN_ERR_CNT,
                                       {5, 0, 0, 0, CAN_ERR_TRX_CANH_NO_WIRE, 0, 17, 3}));
  EXPECT_NE(info.text.find("lost arbitration at bit 5"), std::string::npos) << info.text;
  EXPECT_NE(info.text.find("no ACK"), std::string::npos) << info.text;
  EXPECT_NE(info.text.find("transceiver fault (status 0x04"), std::string::npos) << info.text;
  EXPECT_NE(info.text.find("TX 17 RX 3"), std::string::npos) << info.text;
  EXPECT_FALSE(info.bus_off);
}

TEST(SocketCan, LoadsOptionsAndNamesBadKeys) {
  auto config = platform::Config::parse(R"(
[can]
interface = "can2"
error_frames = false
reconnect_initial_ms = 50
filters = [ { id = 0x18FEF100, mask = 0x00FFFF00, extended = true }, { id = 0x123 } ]
)",
                                        "vehicle.toml");
  ASSERT_TRUE(config) << config.message();
  auto table = config->root().table("can");
  ASSERT_TRUE(table);
  SocketCanOptions options;
  ASSERT_TRUE(load_options(*table, options));
  EXPECT_EQ(options.interface, "can2");
  EXPECT_FALSE(options.error_frames);
  EXPECT_EQ(options.reconnect.initial_ns, 50 * kNsPerMs);
  ASSERT_EQ(options.filters.size(), 2u);
  EXPECT_TRUE(options.filters[0].extended);
  EXPECT_EQ(options.filters[0].mask, 0x00FFFF00u);
  EXPECT_EQ(options.filters[1].mask, 0x7FFu);

  auto bad =
      platform::Config::parse("[can]\ninterface = \"can0\"\nfilters = [ { id = 0x800 } ]\n", "bad.toml");
  ASSERT_TRUE(bad);
  SocketCanOptions ignored;
  const auto status = load_options(*bad->root().table("can"), ignored);
  ASSERT_FALSE(status);
  EXPECT_NE(status.message().find("bad.toml:3"), std::string::npos) << status.message();
  EXPECT_NE(status.message().find("0..0x7FF"), std::string::npos) << status.message();
}

// A real vcan interface, where the kernel has AF_CAN and someone created vcan0
// (`ip link add vcan0 type vcan && ip link set up vcan0`).
TEST(SocketCan, RoundTripOnVcan) {
  auto probe = kernel_sockets()->open("vcan0");
  if (!probe) GTEST_SKIP() << "no vcan0 here: " << probe.message();
  ::close(*probe);
  SocketCanOptions options;
  options.interface = "vcan0";
  options.filters = {{0x123, 0x7FF, false, false}};
  auto bus = SocketCanBus::open(options, kernel_sockets());
  ASSERT_TRUE(bus) << bus.message();
  auto sender = kernel_sockets()->open("vcan0");
  ASSERT_TRUE(sender) << sender.message();
  for (const auto& f : {data_frame(0x124, false, {1}), data_frame(0x123, false, {2, 3})}) {
    const struct can_frame k = to_kernel(f);
    ASSERT_EQ(::write(*sender, &k, sizeof(k)), static_cast<ssize_t>(sizeof(k)));
  }
  CanFrame got;
  ASSERT_EQ((*bus)->read(got, 1000 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(got.id, 0x123u);  // 0x124 was filtered out by the kernel
  EXPECT_EQ(got.length, 2);
  EXPECT_EQ((*bus)->counters().untimestamped, 0u);
  ::close(*sender);
}

}  // namespace
}  // namespace retrace::drivers::socketcan
