// Fuzzes the pipeline configuration (parse_pipeline_config, on top of platform::Config's TOML
// reader; docs/configuration.md). Whatever it accepts must satisfy the ranges the loader promises
// the pipeline, so no later stage has to check them again: the keyframe camera first in a list of
// distinct cameras 0..15, a positive latency budget, a queue of 1..1024, a UDP target split into a
// host and a port 1..65535, and describe() of the result must format.
#include <cstddef>
#include <cstdint>
#include <set>
#include <string_view>

#include "pipeline/pipeline_config.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::pipeline;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto options = parse_pipeline_config(text, "fuzz.toml", "/base");
  if (!options) return 0;
  const PipelineOptions& o = *options;
  if (o.cameras.empty() || o.cameras.front() != o.camera) __builtin_trap();
  if (std::set<int>(o.cameras.begin(), o.cameras.end()).size() != o.cameras.size()) __builtin_trap();
  for (int c : o.cameras) {
    if (c < 0 || (o.cameras.size() > 1 && c > 15)) __builtin_trap();
  }
  if (!(o.latency_budget_ms > 0) || o.queue_capacity < 1 || o.queue_capacity > 1024) __builtin_trap();
  if (!(o.events.stats_interval_s >= 0) || !(o.match.exclude_recent_m >= 0) || o.match.min_database < 1) {
    __builtin_trap();
  }
  if (o.models.engine.threads < 0 || o.models.engine.threads > 256) __builtin_trap();
  if (!o.events.udp.empty()) {
    if (o.events.udp_port < 1 || o.events.udp_port > 65535 || o.events.udp_host.empty() ||
        o.events.udp.rfind(o.events.udp_host, 0) != 0) {
      __builtin_trap();
    }
  }
  // Relative paths were resolved against the base folder.
  for (const std::string* path : {&o.models.place, &o.models.pose, &o.map, &o.rig, &o.events.file}) {
    if (!path->empty() && path->front() != '/') __builtin_trap();
  }
  (void)describe(o);
  return 0;
}
