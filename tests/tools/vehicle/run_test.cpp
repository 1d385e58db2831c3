// `retrace run` on config/aravis-fake.toml (Aravis' fake camera, a looped CAN log) as systemd runs
// it: the test plays the service manager on a unix datagram socket given as NOTIFY_SOCKET, checks
// READY=1, WATCHDOG=1 (the pipeline is processing frames), STATUS= and STOPPING=1, and that the run
// produced keyframe events and stopped cleanly on SIGINT with its latency table. Plus the watchdog's
// progress rule on its own.
#include <fstream>
#include <set>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include "pipeline/pipeline.h"
#include "platform/service_notify.h"
#include "tests/support/time_scale.h"
#include "tests/tools/vehicle/vehicle_fixture.h"

namespace retrace::tools {
namespace {

using pipeline::Progress;

TEST(Watchdog, ProgressNeedsFramesAndEveryEarlierKeyframeThrough) {
  const Progress start{100, 10, 10, 0};
  EXPECT_TRUE(pipeline::made_progress(start, {120, 12, 11, 0}));  // frames move, older keyframes all out
  EXPECT_FALSE(pipeline::made_progress(start, {100, 10, 10, 0})); // no frames: the camera or capture hangs
  // Capture goes on (drop-oldest queues), but a keyframe selected before the last tick is still in
  // a stage: encode, match or the sinks hang.
  EXPECT_FALSE(pipeline::made_progress({100, 10, 9, 0}, {140, 14, 9, 0}));
  EXPECT_TRUE(pipeline::made_progress({100, 10, 9, 0}, {140, 14, 10, 0}));
}

// A bound unix datagram socket, the service manager's end of sd_notify.
class NotifySocket {
 public:
  explicit NotifySocket(const std::string& path) : path_(path) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
    ::unlink(path.c_str());
    bound_ = fd_ >= 0 && path.size() < sizeof(address.sun_path) &&
             ::bind(fd_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0;
    timeval timeout{0, 100'000};
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
  }
  ~NotifySocket() {
    if (fd_ >= 0) ::close(fd_);
    ::unlink(path_.c_str());
  }
  bool bound() const { return bound_; }
  // Every message received so far, one per line of a datagram ("READY=1\nSTATUS=..." splits).
  const std::vector<std::string>& drain() {
    char buffer[4096];
    ssize_t n = 0;
    while ((n = ::recv(fd_, buffer, sizeof(buffer), MSG_DONTWAIT)) > 0) {
      std::string text(buffer, static_cast<std::size_t>(n));
      std::size_t start = 0;
      while (start < text.size()) {
        const auto end = text.find('\n', start);
        messages_.push_back(text.substr(start, end == std::string::npos ? std::string::npos : end - start));
        if (end == std::string::npos) break;
        start = end + 1;
      }
    }
    return messages_;
  }
  bool received(const std::string& prefix) {
    for (const auto& m : drain()) {
      if (m.rfind(prefix, 0) == 0) return true;
    }
    return false;
  }

 private:
  std::string path_;
  int fd_ = -1;
  bool bound_ = false;
  std::vector<std::string> messages_;
};

std::size_t keyframe_events(const std::string& path) {
  std::ifstream in(path);
  std::size_t count = 0;
  for (std::string line; std::getline(in, line);) {
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (!j.is_discarded() && j.value("type", "") == "keyframe") ++count;
  }
  return count;
}

TEST(RetraceRun, OnTheFakeCameraUnderSystemdItNotifiesAndEmitsKeyframes) {
  if (!platform::ServiceNotifier::compiled_in()) GTEST_SKIP() << "built without libsystemd";
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  testing::ScratchDir dir("run");
  // sun_path holds 108 bytes; the scratch folder may be deeper than that.
  const std::string socket_path = "/tmp/retrace-notify-" + std::to_string(::getpid()) + ".sock";
  NotifySocket socket(socket_path);
  ASSERT_TRUE(socket.bound()) << socket_path;
  const std::string events = dir.file("events.jsonl");
  testing::Child child({binary, "run", "--config", std::string(RETRACE_SOURCE_DIR) + "/config/aravis-fake.toml",
                        "--events", events},
                       dir.file("run.out"), {"NOTIFY_SOCKET=" + socket_path, "WATCHDOG_USEC=900000"});
  ASSERT_TRUE(child.spawned());
  const bool going = testing::eventually(
      [&] {
        return !child.running() ||
               (socket.received("READY=1") && socket.received("WATCHDOG=1") && keyframe_events(events) >= 3);
      },
      testing::scaled(std::chrono::seconds(120)));
  const std::string early = platform::read_file(dir.file("run.out")).value_or("");
  ASSERT_TRUE(going && child.running()) << early;
  child.signal(SIGINT);
  // The run drains its queues before it exits (under an emulator that takes minutes), and it goes on
  // notifying meanwhile. The socket is read all along, as systemd reads it: a datagram socket nobody
  // reads fills up (net.unix.max_dgram_qlen), and sd_notify() then blocks the run for good.
  testing::eventually(
      [&] {
        socket.drain();
        return !child.running();
      },
      testing::scaled(std::chrono::seconds(60)));
  EXPECT_EQ(child.wait(std::chrono::seconds(1)), 0);
  const std::string printed = platform::read_file(dir.file("run.out")).value_or("");
  EXPECT_NE(printed.find("latency per keyframe"), std::string::npos) << printed;
  EXPECT_TRUE(socket.received("STOPPING=1"));
  EXPECT_TRUE(socket.received("STATUS=frames "));
  // READY comes before the first watchdog pet, and STOPPING after both.
  const auto& messages = socket.drain();
  auto position = [&](const std::string& prefix) {
    for (std::size_t i = 0; i < messages.size(); ++i) {
      if (messages[i].rfind(prefix, 0) == 0) return i;
    }
    return messages.size();
  };
  EXPECT_LT(position("READY=1"), position("WATCHDOG=1"));
  EXPECT_LT(position("WATCHDOG=1"), position("STOPPING=1"));
  // The keyframes are spaced by the configured 2 m of the logged wheel speed.
  std::ifstream in(events);
  std::vector<double> s;
  for (std::string line; std::getline(in, line);) {
    auto j = nlohmann::json::parse(line);
    if (j["type"] == "keyframe") s.push_back(j["s_m"].get<double>());
  }
  ASSERT_GE(s.size(), 3U);
  for (std::size_t i = 1; i < s.size(); ++i) EXPECT_GE(s[i] - s[i - 1], 2.0 - 1e-9);
}

}  // namespace
}  // namespace retrace::tools
