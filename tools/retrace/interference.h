// Interference: busy worker processes beside a benchmark, standing in for the navigation, control
// and perception work a vehicle computer runs beside Retrace (`retrace bench pipeline
// --interference N`, docs/benchmarks.md, "Under interference"). Each worker is a process of its own at
// the benchmark's own priority, alternating arithmetic (a core kept busy) with passes over a buffer
// larger than a core's cache (its cache and memory bandwidth shared), as `stress-ng --cpu` with a
// memory stressor would; built in so the benchmark needs nothing installed.
#pragma once

#include <sys/types.h>

#include <vector>

#include "platform/result.h"

namespace retrace::tools {

class Interference {
 public:
  // Starts `workers` processes (0: none). They die with this object, or with this process.
  static platform::Result<Interference> start(int workers);
  Interference() = default;
  Interference(Interference&& other) noexcept;
  Interference& operator=(Interference&& other) noexcept;
  ~Interference();

  // Stops and reaps the workers; returns the CPU seconds they used (user + system).
  double stop();
  const std::vector<pid_t>& pids() const { return pids_; }

 private:
  std::vector<pid_t> pids_;
};

}  // namespace retrace::tools
