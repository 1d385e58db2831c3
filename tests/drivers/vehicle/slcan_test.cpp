// SLCAN: the message parser, and SlcanBus against a pseudo-terminal pair whose master side this test
// drives as the adapter (answering commands, sending frames, being unplugged).
#include "drivers/can/slcan/slcan.h"

#include <atomic>
#include <filesystem>
#include <mutex>
#include <set>
#include <thread>
#include <vector>

#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <stdlib.h>
#include <termios.h>
#include <unistd.h>

#include "drivers/can/slcan/slcan_bus.h"
#include "tests/support/test_support.h"

namespace retrace::drivers::slcan {
namespace {

using platform::kNsPerMs;

TEST(SlcanParse, FramesOfEveryKind) {
  auto t = parse_frame("t1232AABB");
  ASSERT_TRUE(t) << t.message();
  EXPECT_EQ(t->frame.id, 0x123u);
  EXPECT_FALSE(t->frame.extended);
  EXPECT_EQ(t->frame.length, 2);
  EXPECT_EQ(t->frame.data[0], 0xAA);
  EXPECT_EQ(t->frame.data[1], 0xBB);
  EXPECT_FALSE(t->timestamp_ms);

  auto ext = parse_frame("T18FEF1008FF0019FFFFFFFFFFEA5F");
  ASSERT_TRUE(ext) << ext.message();
  EXPECT_TRUE(ext->frame.extended);
  EXPECT_EQ(ext->frame.id, 0x18FEF100u);
  EXPECT_EQ(ext->frame.data[2], 0x19);
  ASSERT_TRUE(ext->timestamp_ms);
  EXPECT_EQ(*ext->timestamp_ms, 59999);

  auto remote = parse_frame("r7FF3");
  ASSERT_TRUE(remote) << remote.message();
  EXPECT_TRUE(remote->frame.remote);
  EXPECT_EQ(remote->frame.length, 3);
  auto remote_ext = parse_frame("R000000010");
  ASSERT_TRUE(remote_ext) << remote_ext.message();
  EXPECT_TRUE(remote_ext->frame.extended && remote_ext->frame.remote);
}

TEST(SlcanParse, RejectsMalformedMessagesSayingWhy) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"", "empty"},
      {"x123", "expected a frame"},
      {"t12", "too short"},
      {"t12G1AA", "not hexadecimal"},
      {"t8001AA", "exceeds 11 bits"},
      {"T200000001AA", "exceeds 29 bits"},
      {"t1239", "0..8"},
      {"t1232AA", "expected 9 characters (or 13 with a timestamp), got 7"},
      {"t1231AAEA60", "below 60000"},
      {"t1231ZZ", "data byte 0"},
  };
  for (const auto& [input, expected] : cases) {
    auto r = parse_frame(input);
    ASSERT_FALSE(r) << input;
    EXPECT_NE(r.message().find(expected), std::string::npos) << input << ": " << r.message();
  }
}

TEST(SlcanParse, FormatIsTheInverseOfParse) {
  auto rng = testing::seeded_rng(11);
  for (int i = 0; i < 2000; ++i) {
    CanFrame f;
    f.extended = rng() % 2;
    f.remote = rng() % 5 == 0;
    f.id = static_cast<std::uint32_t>(rng()) & (f.extended ? 0x1FFFFFFFu : 0x7FFu);
    f.length = static_cast<std::uint8_t>(rng() % 9);
    if (!f.remote) {
      for (int b = 0; b < f.length; ++b) f.data[b] = static_cast<std::uint8_t>(rng());
    }
    const std::optional<std::uint16_t> stamp =
        rng() % 2 ? std::optional<std::uint16_t>(static_cast<std::uint16_t>(rng() % 60000)) : std::nullopt;
    auto back = parse_frame(format_frame(f, stamp));
    ASSERT_TRUE(back) << format_frame(f, stamp) << ": " << back.message();
    EXPECT_EQ(back->frame, f);
    EXPECT_EQ(back->timestamp_ms, stamp);
  }
}

TEST(SlcanParse, BitrateCommands) {
  EXPECT_EQ(*bitrate_command(250000), "S5");
  EXPECT_EQ(*bitrate_command(1000000), "S8");
  EXPECT_FALSE(bitrate_command(333333));
}

// The adapter end of a pty pair: answers every command with '\r' (or BEL for those in `refuse`),
// records them, and sends what the test queues.
class FakeAdapter {
 public:
  explicit FakeAdapter(std::set<std::string> refuse = {}) : refuse_(std::move(refuse)) {
    master_ = ::posix_openpt(O_RDWR | O_NOCTTY);
    EXPECT_GE(master_, 0);
    EXPECT_EQ(::grantpt(master_), 0);
    EXPECT_EQ(::unlockpt(master_), 0);
    slave_path_ = ::ptsname(master_);
    termios tio{};
    ::tcgetattr(master_, &tio);
    ::cfmakeraw(&tio);
    ::tcsetattr(master_, TCSANOW, &tio);
    thread_ = std::thread([this] { serve(); });
  }
  ~FakeAdapter() { unplug(); }

  const std::string& slave_path() const { return slave_path_; }
  void send(const std::string& bytes) {
    ASSERT_EQ(::write(master_, bytes.data(), bytes.size()), static_cast<ssize_t>(bytes.size()));
  }
  std::vector<std::string> commands() {
    std::lock_guard lock(mutex_);
    return commands_;
  }
  bool is_open() {
    std::lock_guard lock(mutex_);
    return open_;
  }
  // Closes the master: the slave side sees a hang-up, as when a USB adapter is pulled.
  void unplug() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
    if (master_ >= 0) ::close(master_);
    master_ = -1;
  }

 private:
  void serve() {
    std::string line;
    while (!stop_) {
      pollfd pfd{master_, POLLIN, 0};
      if (::poll(&pfd, 1, 10) <= 0) continue;
      char c = 0;
      if (::read(master_, &c, 1) != 1) continue;
      if (c != '\r') {
        line += c;
        continue;
      }
      const bool refused = refuse_.count(line) > 0;
      {
        std::lock_guard lock(mutex_);
        if (!line.empty()) commands_.push_back(line);
        if (!refused && (line == "O" || line == "L")) open_ = true;
        if (line == "C") open_ = false;
      }
      const char answer = refused ? '\a' : '\r';
      (void)::write(master_, &answer, 1);
      line.clear();
    }
  }

  std::set<std::string> refuse_;
  int master_ = -1;
  std::string slave_path_;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::mutex mutex_;
  std::vector<std::string> commands_;
  bool open_ = false;
};

SlcanOptions options_for(const std::string& device) {
  SlcanOptions options;
  options.device = device;
  options.bitrate = 250000;
  options.reconnect.initial_ns = 5 * kNsPerMs;
  options.reconnect.max_ns = 20 * kNsPerMs;
  return options;
}

ReadResult read_next(SlcanBus& bus, CanFrame& frame) {
  const auto deadline = platform::now_ns() + 2000 * kNsPerMs;
  ReadResult r;
  do {
    r = bus.read(frame, 50 * kNsPerMs);
  } while (r.status == ReadStatus::kTimeout && platform::now_ns() < deadline);
  return r;
}

TEST(SlcanBus, OpensTheChannelAndReceivesFrames) {
  FakeAdapter adapter;
  auto bus = SlcanBus::open(options_for(adapter.slave_path()));
  ASSERT_TRUE(bus) << bus.message();
  EXPECT_EQ(adapter.commands(), (std::vector<std::string>{"C", "S5", "Z1", "O"}));
  EXPECT_TRUE(adapter.is_open());
  adapter.send("T18FEF1008FF0019FFFFFFFFFF0064\rt1230\r");
  CanFrame f;
  ASSERT_EQ(read_next(**bus, f).status, ReadStatus::kOk);
  EXPECT_EQ(f.id, 0x18FEF100u);
  EXPECT_TRUE(f.extended);
  EXPECT_EQ(f.data[2], 0x19);
  ASSERT_EQ(read_next(**bus, f).status, ReadStatus::kOk);  // no timestamp: host time
  EXPECT_EQ(f.id, 0x123u);
  EXPECT_EQ(f.length, 0);
  EXPECT_LE(f.t_ns, platform::now_ns());
  EXPECT_EQ((*bus)->counters().frames, 2u);
}

// The adapter's stamps advance more slowly than the host's clock here (10 ms per frame, sent every
// 30 ms), so the mapping keeps its first offset and the mapped times are spaced exactly as the
// stamps, across the wrap at 60000 ms.
TEST(SlcanBus, UnwrapsAdapterTimestampsOntoThePipelineClock) {
  FakeAdapter adapter;
  auto bus = SlcanBus::open(options_for(adapter.slave_path()));
  ASSERT_TRUE(bus) << bus.message();
  const std::vector<std::uint16_t> stamps = {59980, 59990, 0, 10, 20};
  std::vector<platform::TimeNs> mapped;
  for (auto ms : stamps) {
    CanFrame frame;
    frame.id = 0x10;
    frame.length = 1;
    const auto sent = platform::now_ns();
    adapter.send(format_frame(frame, ms) + "\r");
    CanFrame f;
    ASSERT_EQ(read_next(**bus, f).status, ReadStatus::kOk);
    EXPECT_LE(f.t_ns, platform::now_ns());
    if (mapped.empty()) {
      EXPECT_GE(f.t_ns, sent);
    }
    mapped.push_back(f.t_ns);
    platform::sleep_until_ns(platform::now_ns() + 30 * kNsPerMs);
  }
  for (std::size_t i = 1; i < mapped.size(); ++i) {
    // 200 ppm drift allowance of ~35 ms is 7 us.
    EXPECT_NEAR(static_cast<double>(mapped[i] - mapped[i - 1]), 10.0 * kNsPerMs, 0.05 * kNsPerMs) << i;
  }
}

TEST(SlcanBus, ARefusedCommandFailsOpenNamingIt) {
  FakeAdapter adapter({"S5"});
  auto bus = SlcanBus::open(options_for(adapter.slave_path()));
  ASSERT_FALSE(bus);
  EXPECT_NE(bus.message().find("refused command 'S5'"), std::string::npos) << bus.message();
  EXPECT_NE(bus.message().find(adapter.slave_path()), std::string::npos) << bus.message();
}

TEST(SlcanBus, NoAnswerTimesOut) {
  // A pty nobody serves: the open succeeds, no command is answered.
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY);
  ASSERT_GE(master, 0);
  ASSERT_EQ(::grantpt(master), 0);
  ASSERT_EQ(::unlockpt(master), 0);
  SlcanOptions options = options_for(::ptsname(master));
  options.command_timeout_ns = 50 * kNsPerMs;
  auto bus = SlcanBus::open(options);
  ASSERT_FALSE(bus);
  EXPECT_NE(bus.message().find("no answer to command"), std::string::npos) << bus.message();
  ::close(master);
}

TEST(SlcanBus, CountsMalformedMessagesAndAdapterErrorsAndGoesOn) {
  FakeAdapter adapter;
  auto bus = SlcanBus::open(options_for(adapter.slave_path()));
  ASSERT_TRUE(bus) << bus.message();
  adapter.send("t12G1AA\r\at3211\x42\rt3211AB\r");
  CanFrame f;
  ReadResult r = read_next(**bus, f);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("not hexadecimal"), std::string::npos) << r.message;
  r = read_next(**bus, f);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("BEL"), std::string::npos) << r.message;
  r = read_next(**bus, f);
  ASSERT_EQ(r.status, ReadStatus::kError);  // "t3211B": one character short
  ASSERT_EQ(read_next(**bus, f).status, ReadStatus::kOk);
  EXPECT_EQ(f.id, 0x321u);
  EXPECT_EQ(f.data[0], 0xAB);
  EXPECT_EQ((*bus)->counters().malformed, 2u);
  EXPECT_EQ((*bus)->counters().adapter_errors, 1u);
}

// The adapter is unplugged and comes back as another tty (as USB adapters do); the port path is a
// symlink, like /dev/serial/by-id/..., that follows it.
TEST(SlcanBus, ReconnectsAfterTheAdapterIsUnplugged) {
  testing::ScratchDir dir("slcan");
  const auto link = dir.path() / "usb-CANable";
  auto first = std::make_unique<FakeAdapter>();
  std::filesystem::create_symlink(first->slave_path(), link);
  auto opened = SlcanBus::open(options_for(link.string()));
  ASSERT_TRUE(opened) << opened.message();
  SlcanBus& bus = **opened;
  first->unplug();
  CanFrame f;
  ReadResult r = read_next(bus, f);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("unplugged"), std::string::npos) << r.message;
  EXPECT_FALSE(bus.connected());
  // Still unplugged: attempts fail and say so.
  r = read_next(bus, f);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("reconnect attempt 1 failed"), std::string::npos) << r.message;

  FakeAdapter second;
  std::filesystem::remove(link);
  std::filesystem::create_symlink(second.slave_path(), link);
  const auto deadline = platform::now_ns() + 2000 * kNsPerMs;
  while (!bus.connected() && platform::now_ns() < deadline) (void)bus.read(f, 10 * kNsPerMs);
  ASSERT_TRUE(bus.connected());
  EXPECT_EQ(second.commands(), (std::vector<std::string>{"C", "S5", "Z1", "O"}));
  second.send("t0011550000\r");
  ASSERT_EQ(read_next(bus, f).status, ReadStatus::kOk);
  EXPECT_EQ(f.data[0], 0x55);
  EXPECT_EQ(bus.counters().reconnects, 1u);
}

}  // namespace
}  // namespace retrace::drivers::slcan
