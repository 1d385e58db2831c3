#include "platform/realtime.h"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <sys/resource.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <thread>

#include <fmt/format.h>
#include <fmt/ranges.h>

namespace retrace::platform {
namespace {

std::string limit_text(rlim_t value) {
  return value == RLIM_INFINITY ? std::string("unlimited") : std::to_string(value);
}

Status pin(const std::vector<int>& cpus, std::string_view role) {
  cpu_set_t set;
  CPU_ZERO(&set);
  for (int cpu : cpus) CPU_SET(cpu, &set);
  if (const int e = pthread_setaffinity_np(pthread_self(), sizeof set, &set); e != 0) {
    return make_error("realtime.cpus.{} = {}: cannot pin the thread: {}", role, fmt::join(cpus, ","),
                      std::strerror(e));
  }
  return {};
}

Status raise_priority(int priority, std::string_view where) {
  sched_param param{};
  param.sched_priority = priority;
  if (const int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &param); e != 0) {
    rlimit limit{};
    getrlimit(RLIMIT_RTPRIO, &limit);
    return make_error(
        "{}priority = {}: SCHED_FIFO was refused ({}): it needs CAP_SYS_NICE or a real-time priority limit "
        "(`ulimit -r`, LimitRTPRIO= in a systemd unit) of at least {} (this process's: {}); set priority = 0 "
        "to run on the normal scheduler",
        where, priority, std::strerror(e), priority, limit_text(limit.rlim_cur));
  }
  return {};
}

}  // namespace

Status check_realtime(const RealtimeOptions& options, std::string_view where) {
  if (options.priority < 0 || options.priority > 99) {
    return make_error("{}priority = {}: expected 0 (the normal scheduler) or a SCHED_FIFO priority 1..99", where,
                      options.priority);
  }
  cpu_set_t allowed;
  CPU_ZERO(&allowed);
  if (sched_getaffinity(0, sizeof allowed, &allowed) != 0) {
    return make_error("{}cpus: cannot read the CPUs this process may use: {}", where, std::strerror(errno));
  }
  for (const auto& [role, cpus] : options.cpus) {
    if (std::ranges::find(kThreadRoles, role) == std::end(kThreadRoles)) {
      return make_error("{}cpus.{}: no such thread; expected one of {}", where, role, fmt::join(kThreadRoles, ", "));
    }
    if (cpus.empty()) return make_error("{}cpus.{}: expected at least one CPU number", where, role);
    for (int cpu : cpus) {
      if (cpu < 0 || cpu >= CPU_SETSIZE || !CPU_ISSET(cpu, &allowed)) {
        return make_error("{}cpus.{}: CPU {} is not one this process may run on (it may use {} CPUs, numbered "
                          "from 0: see `taskset -p $$`)",
                          where, role, cpu, CPU_COUNT(&allowed));
      }
    }
  }
  if (options.priority > 0) {
    // Tried on a thread of its own so the caller's scheduling is left as it was.
    Status tried;
    std::thread([&] { tried = raise_priority(options.priority, where); }).join();
    if (!tried) return tried;
  }
  if (options.lock_memory) {
    rlimit limit{};
    getrlimit(RLIMIT_MEMLOCK, &limit);
    // With CAP_IPC_LOCK the limit does not apply; without, a limit below a run's size fails later.
    if (limit.rlim_cur != RLIM_INFINITY && mlockall(MCL_CURRENT) != 0) {
      return make_error("{}lock_memory = true: mlockall was refused ({}): it needs CAP_IPC_LOCK or a locked-memory "
                        "limit (`ulimit -l`, LimitMEMLOCK= in a systemd unit) above the run's size (this "
                        "process's: {} bytes); set lock_memory = false",
                        where, std::strerror(errno), limit_text(limit.rlim_cur));
    }
    munlockall();
  }
  return {};
}

Status lock_memory(const RealtimeOptions& options, std::string_view where) {
  if (!options.lock_memory) return {};
  if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
    rlimit limit{};
    getrlimit(RLIMIT_MEMLOCK, &limit);
    return make_error("{}lock_memory = true: mlockall was refused ({}); locked-memory limit {} bytes", where,
                      std::strerror(errno), limit_text(limit.rlim_cur));
  }
  return {};
}

Status apply_to_this_thread(const RealtimeOptions& options, std::string_view role) {
  if (const auto cpus = options.cpus.find(std::string(role)); cpus != options.cpus.end()) {
    if (auto s = pin(cpus->second, role); !s) return s;
  }
  if (options.priority > 0) return raise_priority(options.priority, "realtime.");
  return {};
}

std::string describe(const RealtimeOptions& options) {
  if (!options.any()) return "realtime: off";
  std::string pinned;
  for (const auto& [role, cpus] : options.cpus) pinned += fmt::format(" {}={}", role, fmt::join(cpus, ","));
  return fmt::format("realtime: lock_memory={} priority={}{}", options.lock_memory,
                     options.priority > 0 ? fmt::format("SCHED_FIFO {}", options.priority) : std::string("normal"),
                     pinned.empty() ? std::string(" cpus=unpinned") : " cpus:" + pinned);
}

}  // namespace retrace::platform
