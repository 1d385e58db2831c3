#include "platform/side_thread.h"

#include <cassert>
#include <utility>

namespace retrace::platform {

SideThread::SideThread(std::function<void()> on_start)
    : thread_([this, on_start = std::move(on_start)] { loop(on_start); }) {}

SideThread::~SideThread() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  wake_.notify_one();
  thread_.join();
}

void SideThread::start_erased(void* task, void (*call)(void*)) {
  {
    std::lock_guard lock(mutex_);
    assert(task_ == nullptr && "SideThread::start before the previous task was waited for");
    task_ = task;
    call_ = call;
    running_ = true;
  }
  wake_.notify_one();
}

void SideThread::wait() {
  std::unique_lock lock(mutex_);
  done_.wait(lock, [&] { return !running_; });
  task_ = nullptr;
  if (error_) std::rethrow_exception(std::exchange(error_, nullptr));
}

void SideThread::loop(const std::function<void()>& on_start) {
  if (on_start) on_start();
  std::unique_lock lock(mutex_);
  for (;;) {
    wake_.wait(lock, [&] { return stop_ || (running_ && task_ != nullptr); });
    if (running_ && task_ != nullptr) {
      void* task = task_;
      auto* call = call_;
      lock.unlock();
      std::exception_ptr error;
      try {
        call(task);
      } catch (...) {
        error = std::current_exception();
      }
      lock.lock();
      error_ = error;
      running_ = false;
      done_.notify_one();
      continue;
    }
    if (stop_) return;
  }
}

}  // namespace retrace::platform
