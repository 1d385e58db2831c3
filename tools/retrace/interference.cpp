#include "tools/retrace/interference.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <utility>
#include <vector>

namespace retrace::tools {
namespace {

// 32 MiB: larger than the last-level cache a core of a vehicle computer or this host gets to itself.
constexpr std::size_t kBufferBytes = 32u << 20;

[[noreturn]] void work(std::vector<unsigned char>& buffer, pid_t benchmark) {
  prctl(PR_SET_PDEATHSIG, SIGKILL);  // never outlive the benchmark
  // The benchmark may have died between fork() and prctl(): then no signal comes.
  if (getppid() != benchmark) _exit(0);
  volatile double sink = 0;
  for (unsigned round = 0;; ++round) {
    double x = 1.0 + round;
    for (int i = 0; i < 2'000'000; ++i) x = x * 1.0000001 + 0.5 / x;  // a core's arithmetic units
    sink = sink + x;
    for (std::size_t i = 0; i < buffer.size(); i += 64) buffer[i] = static_cast<unsigned char>(buffer[i] + round);
  }
}

double cpu_seconds(const rusage& usage) {
  return static_cast<double>(usage.ru_utime.tv_sec + usage.ru_stime.tv_sec) +
         static_cast<double>(usage.ru_utime.tv_usec + usage.ru_stime.tv_usec) * 1e-6;
}

}  // namespace

platform::Result<Interference> Interference::start(int workers) {
  Interference out;
  if (workers < 0) return platform::make_error("--interference {}: expected a number of workers >= 0", workers);
  // The buffer is made before fork: a child of a threaded process should not allocate.
  std::vector<unsigned char> buffer(workers > 0 ? kBufferBytes : 0, 1);
  const pid_t benchmark = getpid();
  for (int i = 0; i < workers; ++i) {
    const pid_t pid = fork();
    if (pid < 0) {
      return platform::make_error("--interference {}: cannot start worker {}: {}", workers, i + 1,
                                  std::strerror(errno));
    }
    if (pid == 0) work(buffer, benchmark);
    out.pids_.push_back(pid);
  }
  return out;
}

Interference::Interference(Interference&& other) noexcept : pids_(std::exchange(other.pids_, {})) {}

Interference& Interference::operator=(Interference&& other) noexcept {
  if (this != &other) {
    stop();
    pids_ = std::exchange(other.pids_, {});
  }
  return *this;
}

Interference::~Interference() { stop(); }

double Interference::stop() {
  double seconds = 0;
  for (const pid_t pid : pids_) kill(pid, SIGKILL);
  for (const pid_t pid : pids_) {
    int status = 0;
    rusage usage{};
    while (wait4(pid, &status, 0, &usage) < 0 && errno == EINTR) {
    }
    seconds += cpu_seconds(usage);
  }
  pids_.clear();
  return seconds;
}

}  // namespace retrace::tools
