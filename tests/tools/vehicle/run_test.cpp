// `retrace run` on config/aravis-fake.toml (Aravis' fake camera, a looped CAN log) as systemd runs
// it: the test plays the service manager on a unix datagram socket given as NOTIFY_SOCKET, checks
// READY=1, WATCHDOG=1 (the pipeline is processing frames), STATUS= and STOPPING=1, and that the run
// produced keyframe events and stopped cleanly on SIGINT with its latency table. Plus the watchdog's
// progress rule on its own.
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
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

// libfaketime, which makes the wall clock (CLOCK_REALTIME) of the process it is preloaded into read
// what a file says, read again at every call: the clock steps as NTP or PTP would step it.
std::string faketime_library() {
  for (const auto& dir : {"/usr/lib/x86_64-linux-gnu/faketime", "/usr/lib/aarch64-linux-gnu/faketime",
                          "/usr/lib/faketime"}) {
    const std::string path = std::string(dir) + "/libfaketimeMT.so.1";
    if (std::filesystem::exists(path)) return path;
  }
  return {};
}

// The wall clock stepped back an hour, then forward two, under `retrace run` (NTP correcting a
// vehicle computer that booted without time, PTP taking a new grandmaster). The pipeline times on
// CLOCK_MONOTONIC, but the fake camera stamps its frames with the wall clock, as a camera on PTP
// time does: each step reaches the pipeline as a step of the camera's clock. The run must log the
// steps, keep making keyframes after each, and neither frame times nor latencies may jump.
TEST(RetraceRun, TheClockSteppingBackAndForwardMidRunIsLoggedAndKeyframesGoOnInOrder) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  const std::string faketime = faketime_library();
  if (faketime.empty()) GTEST_SKIP() << "libfaketime not installed (Debian: faketime)";
  testing::ScratchDir dir("run_clock_step");
  const std::string offset = dir.file("wall-clock-offset");
  auto set_offset = [&](const char* spec) { std::ofstream(offset) << spec << "\n"; };
  set_offset("+0");
  const std::string events = dir.file("events.jsonl");
  testing::Child child({binary, "run", "--config", std::string(RETRACE_SOURCE_DIR) + "/config/aravis-fake.toml",
                        "--events", events},
                       dir.file("run.out"),
                       {"LD_PRELOAD=" + faketime, "FAKETIME_TIMESTAMP_FILE=" + offset, "FAKETIME_NO_CACHE=1",
                        "FAKETIME_DONT_FAKE_MONOTONIC=1", "NO_FAKE_STAT=1"});
  ASSERT_TRUE(child.spawned());
  auto keyframes_reach = [&](std::size_t count) {
    return testing::eventually([&] { return !child.running() || keyframe_events(events) >= count; },
                               testing::scaled(std::chrono::seconds(120))) &&
           child.running();
  };
  ASSERT_TRUE(keyframes_reach(3)) << platform::read_file(dir.file("run.out")).value_or("");
  std::vector<std::size_t> at_step;
  for (const char* spec : {"-3600", "+3600"}) {
    set_offset(spec);
    at_step.push_back(keyframe_events(events));
    ASSERT_TRUE(keyframes_reach(at_step.back() + 3))
        << "no keyframes after the clock step " << spec << ":\n" << platform::read_file(dir.file("run.out")).value_or("");
  }
  child.signal(SIGINT);
  testing::eventually([&] { return !child.running(); }, testing::scaled(std::chrono::seconds(60)));
  EXPECT_EQ(child.wait(std::chrono::seconds(1)), 0);
  const std::string printed = platform::read_file(dir.file("run.out")).value_or("");
  // The step as the camera's clock saw it: the wall clock's, within the frames' timing (ms).
  auto logged_step = [&](const std::string& direction) {
    std::smatch m;
    const std::regex pattern("the camera's clock stepped " + direction + " by ([0-9.]+) s");
    return std::regex_search(printed, m, pattern) ? std::stod(m[1]) : -1.0;
  };
  EXPECT_NEAR(logged_step("back"), 3600.0, 0.5) << printed;
  EXPECT_NEAR(logged_step("forward"), 7200.0, 0.5) << printed;
  // A clock step is no change of the model files (their times on disk did not move).
  EXPECT_EQ(printed.find("model file was"), std::string::npos) << printed;

  std::ifstream in(events);
  std::int64_t last_t = 0;
  double last_s = -1;
  std::size_t keyframes = 0;
  for (std::string line; std::getline(in, line);) {
    const auto j = nlohmann::json::parse(line);
    if (j["type"] != "keyframe") continue;
    ++keyframes;
    const auto t = j["t_ns"].get<std::int64_t>();
    EXPECT_GT(t, last_t) << "keyframe " << j["keyframe"] << ": frame times must keep increasing";
    EXPECT_LT(t - last_t, last_t == 0 ? t + 1 : 60 * std::int64_t{1'000'000'000}) << "a jump of the frame time";
    EXPECT_GE(j["s_m"].get<double>(), last_s);
    const double total = j["latency_ms"]["total"].get<double>();
    EXPECT_GE(total, 0.0);
    EXPECT_LT(total, 60'000.0) << "a latency carrying the step";
    last_t = t;
    last_s = j["s_m"].get<double>();
  }
  EXPECT_GE(keyframes, at_step.back() + 3);
}

// The model files replaced under a running service (a package upgrade renames a new file over the
// old one; `cp` rewrites it in place; someone removes it): the run keeps the models it loaded,
// makes keyframes on, and says once per file what happened, in a `device` event and the log.
TEST(RetraceRun, AModelFileRewrittenOrRemovedUnderTheRunIsReportedAndTheRunGoesOnWithWhatItLoaded) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  testing::ScratchDir dir("run_model_changed");
  const std::string source = RETRACE_SOURCE_DIR;
  const std::string place = dir.file("place-int8.safetensors");
  const std::string pose = dir.file("pose-int8.safetensors");
  std::filesystem::copy_file(source + "/models/shipped/place-int8.safetensors", place);
  std::filesystem::copy_file(source + "/models/shipped/pose-int8.safetensors", pose);
  std::string config = platform::read_file(source + "/config/aravis-fake.toml").value_or("");
  ASSERT_FALSE(config.empty());
  for (const auto& [from, to] : {std::pair{std::string("../models/shipped/"), dir.file("")},
                                 std::pair{std::string("\"aravis-fake-can.log\""),
                                           "\"" + source + "/config/aravis-fake-can.log\""}}) {
    for (auto at = config.find(from); at != std::string::npos; at = config.find(from, at + to.size()))
      config.replace(at, from.size(), to);
  }
  std::ofstream(dir.file("run.toml")) << config;
  const std::string events = dir.file("events.jsonl");
  testing::Child child({binary, "run", "--config", dir.file("run.toml"), "--events", events}, dir.file("run.out"));
  ASSERT_TRUE(child.spawned());
  auto changed_events = [&] {
    std::map<std::string, std::string> changed;  // device -> message
    std::ifstream in(events);
    for (std::string line; std::getline(in, line);) {
      auto j = nlohmann::json::parse(line, nullptr, false);
      if (!j.is_discarded() && j.value("type", "") == "device" && j.value("status", "") == "changed")
        changed[j["device"]] = j["message"];
    }
    return changed;
  };
  auto keyframes_reach = [&](std::size_t count) {
    return testing::eventually([&] { return !child.running() || keyframe_events(events) >= count; },
                               testing::scaled(std::chrono::seconds(120))) &&
           child.running();
  };
  ASSERT_TRUE(keyframes_reach(3)) << platform::read_file(dir.file("run.out")).value_or("");
  EXPECT_TRUE(changed_events().empty());
  std::ofstream(place, std::ios::trunc) << "not a model any more";  // rewritten in place, shorter
  std::filesystem::remove(pose);
  const std::size_t at_change = keyframe_events(events);
  ASSERT_TRUE(keyframes_reach(at_change + 5)) << platform::read_file(dir.file("run.out")).value_or("");
  child.signal(SIGINT);
  testing::eventually([&] { return !child.running(); }, testing::scaled(std::chrono::seconds(60)));
  EXPECT_EQ(child.wait(std::chrono::seconds(1)), 0);
  const auto changed = changed_events();
  ASSERT_EQ(changed.size(), 2u) << platform::read_file(dir.file("run.out")).value_or("");
  EXPECT_NE(changed.at("model:place").find("was rewritten on disk"), std::string::npos) << changed.at("model:place");
  EXPECT_NE(changed.at("model:pose").find("was removed on disk"), std::string::npos) << changed.at("model:pose");
  EXPECT_NE(changed.at("model:place").find("goes on with the model it loaded"), std::string::npos);
  const std::string printed = platform::read_file(dir.file("run.out")).value_or("");
  EXPECT_NE(printed.find("the place model file was rewritten"), std::string::npos) << printed;
}

}  // namespace
}  // namespace retrace::tools
