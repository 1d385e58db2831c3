// Real-time behaviour of the pipeline's threads ([realtime] in the config, docs/configuration.md):
// memory locked so no page of the process is paged out or faulted in again, each thread pinned to
// the CPUs configured for its role, and a SCHED_FIFO priority above the vehicle computer's other
// work. Everything is off by default. Options the process may not apply are refused before any
// thread starts, with a message naming the key and what would permit it, never ignored: a vehicle
// that was told to run at priority 20 and silently runs at 0 misses its budget under load without
// saying why.
#pragma once

#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "platform/result.h"

namespace retrace::platform {

struct RealtimeOptions {
  bool lock_memory = false;  // mlockall(MCL_CURRENT | MCL_FUTURE) before the run
  int priority = 0;          // SCHED_FIFO priority (1..99) of the pipeline's threads; 0: the normal scheduler
  std::map<std::string, std::vector<int>> cpus;  // by thread role (kThreadRoles); absent: not pinned

  bool any() const { return lock_memory || priority > 0 || !cpus.empty(); }
};

// The roles a thread of the pipeline takes (docs/pipeline.md): one per stage, the structure check's
// side thread, and the CAN readers.
inline constexpr std::string_view kThreadRoles[] = {"capture", "encode", "structure", "match", "regress", "can"};

// Whether this process may apply `options` here: CPUs it may run on, a priority the scheduler lets
// it take (tried on a short-lived thread), memory it may lock. `where` prefixes each message (the
// config file's section). Changes nothing.
Status check_realtime(const RealtimeOptions& options, std::string_view where);

// Locks the process's memory now and for what it maps later (when options.lock_memory).
Status lock_memory(const RealtimeOptions& options, std::string_view where);

// Pins the calling thread to its role's CPUs and gives it the configured priority. Once
// check_realtime() passed this fails only if the system changed since.
Status apply_to_this_thread(const RealtimeOptions& options, std::string_view role);

// One line for the log: "realtime: off" or what is applied.
std::string describe(const RealtimeOptions& options);

}  // namespace retrace::platform
