#include "tools/retrace/stop_signals.h"

#include <ctime>

#include <pthread.h>

namespace retrace::tools {

StopSignals::StopSignals(std::function<void(int)> on_signal) : on_signal_(std::move(on_signal)) {
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set, &previous_);
  watcher_ = std::thread([this, set] {
    bool signalled = false;
    while (!done_.load()) {
      const timespec period{0, 100'000'000};  // how often done_ is looked at
      const int signal = sigtimedwait(&set, nullptr, &period);
      if (signal <= 0) continue;
      if (signalled) {
        // Stopping is taking too long for the user: the default action ends the process.
        std::signal(signal, SIG_DFL);
        pthread_sigmask(SIG_UNBLOCK, &set, nullptr);
        std::raise(signal);
      }
      signalled = true;
      on_signal_(signal);
    }
  });
}

StopSignals::~StopSignals() {
  done_.store(true);
  watcher_.join();
  pthread_sigmask(SIG_SETMASK, &previous_, nullptr);
}

}  // namespace retrace::tools
