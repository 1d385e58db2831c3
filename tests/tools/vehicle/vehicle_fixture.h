// What the `retrace record` / `retrace run` tests share: a vehicle config on Aravis' in-process
// fake camera and a CAN log of J1939 wheel speed played through the candump bus, a child process
// of the retrace binary with its output in a file, and waiting for a condition without assuming
// how fast the machine is.
#pragma once

#include <algorithm>
#include <chrono>
#include <csignal>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>

#include "drivers/can/candump/candump.h"
#include "drivers/can/odometry/j1939.h"
#include "drivers/can/odometry/odometry.h"
#include "drivers/can/odometry/signals.h"
#include "platform/text.h"
#include "tests/support/test_support.h"

extern char** environ;

namespace retrace::testing {

// 1 s of CCVS at 50 Hz, speeding up from 1 to 3 m/s, logged long ago (the bus restamps it).
inline std::vector<drivers::CanFrame> wheel_speed_log() {
  std::vector<drivers::CanFrame> frames;
  const platform::TimeNs start = 1'600'000'000 * platform::kNsPerSecond;
  for (int i = 0; i < 50; ++i) {
    frames.push_back(drivers::j1939::encode_ccvs(start + i * 20 * platform::kNsPerMs, 1.0 + i * 0.04, 0));
  }
  return frames;
}

inline void write_log(const std::filesystem::path& path, const std::vector<drivers::CanFrame>& frames) {
  std::string text;
  for (const auto& frame : frames) text += drivers::candump::format_line(frame, "can0") + "\n";
  write_text(path, text);
}

// The distance odometry makes of `frames` (the decoder the recorder and replay use).
inline double distance_of(const std::vector<drivers::CanFrame>& frames) {
  auto decoder = drivers::odometry::OdometryDecoder::create({drivers::odometry::j1939_ccvs_preset(0)}, {});
  if (!decoder) return -1;
  for (const auto& frame : frames) decoder->add(frame, "can0");
  return decoder->total_distance_m();
}

inline std::string fake_camera_config(int width, int height, double fps, const std::string& can_log) {
  return "[cameras.left]\nkind = \"aravis\"\ncamera = \"Fake_1\"\npixel_format = \"Mono8\"\nwidth = " +
         std::to_string(width) + "\nheight = " + std::to_string(height) + "\nfps = " + std::to_string(fps) +
         "\noutput = \"gray8\"\n\n[can.can0]\nkind = \"candump\"\nfile = \"" + can_log +
         "\"\n\n[odometry]\n[[odometry.signals]]\nrole = \"wheel_speed\"\nkind = \"j1939_ccvs\"\n"
         "source_address = 0\ninterface = \"can0\"\n";
}

// A child process with stdout and stderr in `output_file`, extra environment variables in `env`.
class Child {
 public:
  Child(const std::vector<std::string>& args, const std::string& output_file,
        const std::vector<std::string>& env = {}) {
    std::vector<char*> argv;
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    std::vector<std::string> environment(env);
    for (char** e = environ; *e != nullptr; ++e) environment.emplace_back(*e);
    std::vector<char*> envp;
    for (auto& e : environment) envp.push_back(e.data());
    envp.push_back(nullptr);
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 1, output_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    spawned_ = posix_spawn(&pid_, argv[0], &actions, nullptr, argv.data(), envp.data()) == 0;
    posix_spawn_file_actions_destroy(&actions);
  }
  ~Child() {
    if (spawned_ && !reaped_) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }
  bool spawned() const { return spawned_; }
  void signal(int number) const { ::kill(pid_, number); }
  // Whether it is still running (reaps it and keeps the status when it is not).
  bool running() {
    if (reaped_) return false;
    if (::waitpid(pid_, &status_, WNOHANG) == pid_) reaped_ = true;
    return !reaped_;
  }
  // The exit status once it ended by itself within `limit`, or -1.
  int wait(std::chrono::seconds limit) {
    const auto deadline = std::chrono::steady_clock::now() + limit;
    while (running() && std::chrono::steady_clock::now() < deadline) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    if (!reaped_ || !WIFEXITED(status_)) return -1;
    return WEXITSTATUS(status_);
  }

 private:
  pid_t pid_ = -1;
  bool spawned_ = false;
  bool reaped_ = false;
  int status_ = 0;
};

// Polls `condition` until it holds or `limit` passes; the limit only keeps a broken build from
// hanging the test run (the assertion is on the condition, never on the time).
inline bool eventually(const std::function<bool()>& condition, std::chrono::seconds limit) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  while (!condition()) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return true;
}

inline std::size_t count_lines(const std::string& path) {
  const auto text = platform::read_file(path).value_or("");
  return static_cast<std::size_t>(std::count(text.begin(), text.end(), '\n'));
}

}  // namespace retrace::testing
