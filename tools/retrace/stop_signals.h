// StopSignals: SIGINT and SIGTERM (Ctrl-C, `systemctl stop`) turned into a callback on a thread of
// its own, so the long-running commands (`retrace record`, `retrace run`) stop cleanly: the
// callback raises a stop flag, the command flushes and finishes its files and prints its summary.
//
// The signals are blocked in the calling thread and in every thread started after the
// constructor (they inherit the mask), and taken with sigtimedwait() by the watcher, so no
// async-signal-safety rules apply to the callback. Construct it before starting other threads.
// The destructor stops the watcher and restores the mask. A second signal while stopping is
// passed on with its default action, so a stuck stop can still be interrupted.
//
// Thread-safety: the callback runs on the watcher thread.
#pragma once

#include <atomic>
#include <csignal>
#include <functional>
#include <thread>

namespace retrace::tools {

class StopSignals {
 public:
  explicit StopSignals(std::function<void(int signal)> on_signal);
  ~StopSignals();
  StopSignals(const StopSignals&) = delete;
  StopSignals& operator=(const StopSignals&) = delete;

 private:
  std::function<void(int)> on_signal_;
  sigset_t previous_{};
  std::atomic<bool> done_{false};
  std::thread watcher_;
};

}  // namespace retrace::tools
