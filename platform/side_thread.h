// SideThread: one long-lived thread that runs one task at a time beside its owner, who starts a task
// and later waits for it. It replaces a thread (or std::async) per task: a keyframe's block matching
// runs beside its CNN and features (docs/pipeline.md), and starting a thread per keyframe costs a
// clone(2), a fresh stack and its page faults every time, which a real-time loop must not
// (docs/benchmarks.md, "allocations per keyframe"). Starting a task allocates nothing: the task is
// borrowed, not copied, so it must stay alive until wait() returns.
//
// Thread-safety: start() and wait() are called by the owner's thread only; the task runs on the side
// thread. An exception the task throws is rethrown by wait().
#pragma once

#include <condition_variable>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>

namespace retrace::platform {

class SideThread {
 public:
  // `on_start` runs first on the new thread (e.g. to pin it to a CPU: platform/realtime.h).
  explicit SideThread(std::function<void()> on_start = {});
  ~SideThread();
  SideThread(const SideThread&) = delete;
  SideThread& operator=(const SideThread&) = delete;

  // Runs `task` on the side thread; the previous task must have been waited for.
  template <typename Task>
  void start(Task& task) {
    start_erased(&task, [](void* t) { (*static_cast<Task*>(t))(); });
  }
  // Blocks until the started task returned; returns at once when none is running. Rethrows.
  void wait();

 private:
  void start_erased(void* task, void (*call)(void*));
  void loop(const std::function<void()>& on_start);

  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
  void* task_ = nullptr;  // guarded by mutex_; non-null while a task is pending or running
  void (*call_)(void*) = nullptr;
  bool running_ = false;  // guarded by mutex_
  bool stop_ = false;     // guarded by mutex_
  std::exception_ptr error_;
  std::thread thread_;  // last: started once the members above exist
};

}  // namespace retrace::platform
