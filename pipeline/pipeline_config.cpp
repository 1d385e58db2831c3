#include "pipeline/pipeline_config.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <set>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "platform/config.h"

namespace retrace::pipeline {
namespace {

using platform::ConfigTable;
using platform::Status;

Status expect(const ConfigTable& table, bool ok, std::string_view key, std::string_view expected) {
  if (ok) return {};
  return platform::make_error("{}: key '{}': expected {}", table.where(key), table.path(key), expected);
}

std::string resolve(const std::string& base_dir, const std::string& path) {
  if (path.empty() || std::filesystem::path(path).is_absolute()) return path;
  return (std::filesystem::path(base_dir) / path).lexically_normal().string();
}

Status load_pipeline_section(const ConfigTable& t, PipelineOptions& o) {
  if (auto s = t.reject_unknown({"camera", "cameras", "latency_budget_ms", "queue_capacity", "queue_policy",
                                 "map", "session_name", "rig"});
      !s) {
    return s;
  }
  std::string policy = "auto";
  for (auto s : {t.get("camera", o.camera), t.get("latency_budget_ms", o.latency_budget_ms),
                 t.get("queue_capacity", o.queue_capacity), t.get("queue_policy", policy),
                 t.get("map", o.map), t.get("session_name", o.session_name), t.get("rig", o.rig)}) {
    if (!s) return s;
  }
  if (auto s = expect(t, o.camera >= 0, "camera", "a camera index >= 0"); !s) return s;
  if (t.contains("cameras")) {
    std::vector<double> listed;
    if (auto s = t.get("cameras", listed); !s) return s;
    o.cameras.clear();
    bool valid = !listed.empty();
    for (double c : listed) {
      valid = valid && c >= 0 && c < 16 && c == std::floor(c);
      if (valid) o.cameras.push_back(static_cast<int>(c));
    }
    valid = valid && std::set<int>(o.cameras.begin(), o.cameras.end()).size() == o.cameras.size();
    if (auto s =
            expect(t, valid, "cameras", "a list of distinct camera indices 0..15, the keyframe camera first");
        !s) {
      return s;
    }
    if (t.contains("camera") && o.cameras.front() != o.camera) {
      return expect(t, false, "cameras", fmt::format("the keyframe camera (camera = {}) first", o.camera));
    }
    o.camera = o.cameras.front();
  } else {
    o.cameras = {o.camera};
  }
  if (auto s = expect(t, o.latency_budget_ms > 0, "latency_budget_ms", "a positive time in ms"); !s) return s;
  if (auto s = expect(t, o.queue_capacity >= 1 && o.queue_capacity <= 1024, "queue_capacity", "1..1024"); !s) {
    return s;
  }
  if (policy == "auto") {
    o.queue_mode = QueueMode::kAuto;
  } else if (policy == "block") {
    o.queue_mode = QueueMode::kBlock;
  } else if (policy == "drop-oldest") {
    o.queue_mode = QueueMode::kDropOldest;
  } else {
    return expect(t, false, "queue_policy", "\"auto\", \"block\" or \"drop-oldest\"");
  }
  return {};
}

Status load_match(const ConfigTable& t, MatchOptions& o) {
  if (auto s = t.reject_unknown({"exclude_recent_m", "min_database"}); !s) return s;
  for (auto s : {t.get("exclude_recent_m", o.exclude_recent_m), t.get("min_database", o.min_database)}) {
    if (!s) return s;
  }
  if (auto s = expect(t, o.exclude_recent_m >= 0, "exclude_recent_m", "a distance >= 0"); !s) return s;
  return expect(t, o.min_database >= 1, "min_database", "an integer >= 1");
}

Status load_models(const ConfigTable& t, ModelOptions& o) {
  if (auto s = t.reject_unknown({"place", "pose", "engine", "threads"}); !s) return s;
  for (auto s : {t.get("place", o.place), t.get("pose", o.pose), t.get("engine", o.engine.kind),
                 t.get("threads", o.engine.threads)}) {
    if (!s) return s;
  }
  bool known = false;
  std::string kinds;
  for (const auto& kind : models::engine_kinds()) {
    known = known || kind == o.engine.kind;
    kinds += (kinds.empty() ? "" : ", ") + kind;
  }
  if (auto s = expect(t, known, "engine", "one of: " + kinds); !s) return s;
  return expect(t, o.engine.threads >= 0 && o.engine.threads <= 256, "threads", "0 (all cores) .. 256");
}

Status load_events(const ConfigTable& t, EventOptions& o) {
  if (auto s = t.reject_unknown({"file", "stdout", "udp", "stats_interval_s", "keyframes"}); !s) return s;
  for (auto s : {t.get("file", o.file), t.get("stdout", o.to_stdout), t.get("udp", o.udp),
                 t.get("stats_interval_s", o.stats_interval_s), t.get("keyframes", o.keyframes)}) {
    if (!s) return s;
  }
  if (!o.udp.empty()) {
    const auto colon = o.udp.rfind(':');
    int port = 0;
    bool ok = colon != std::string::npos && colon > 0;
    if (ok) {
      const char* begin = o.udp.data() + colon + 1;
      const char* end = o.udp.data() + o.udp.size();
      const auto [last, error] = std::from_chars(begin, end, port);
      ok = error == std::errc{} && last == end && port >= 1 && port <= 65535;
    }
    if (auto s = expect(t, ok, "udp", "\"host:port\" with a port 1..65535"); !s) return s;
    o.udp_host = o.udp.substr(0, colon);
    o.udp_port = port;
  }
  return expect(t, o.stats_interval_s >= 0, "stats_interval_s", "a time >= 0 in seconds");
}

Status load_lens(const ConfigTable& t, drivers::UndistortOptions& o) {
  if (auto s = t.reject_unknown({"undistort", "hfov_deg", "width", "height"}); !s) return s;
  for (auto s : {t.get("undistort", o.mode), t.get("hfov_deg", o.hfov_deg), t.get("width", o.width),
                 t.get("height", o.height)}) {
    if (!s) return s;
  }
  if (auto s = expect(t, o.mode == "pinhole" || o.mode == "none", "undistort", "\"pinhole\" or \"none\"");
      !s) {
    return s;
  }
  if (auto s =
          expect(t, o.hfov_deg >= drivers::kMinPinholeHfovDeg && o.hfov_deg <= drivers::kMaxPinholeHfovDeg,
                 "hfov_deg",
                 fmt::format("{}..{} degrees (a pinhole camera cannot see 180)", drivers::kMinPinholeHfovDeg,
                             drivers::kMaxPinholeHfovDeg));
      !s) {
    return s;
  }
  const std::string size = fmt::format("0 (the fisheye image's) .. {} pixels", drivers::kMaxPinholeSidePx);
  if (auto s = expect(t, o.width >= 0 && o.width <= drivers::kMaxPinholeSidePx, "width", size); !s) return s;
  return expect(t, o.height >= 0 && o.height <= drivers::kMaxPinholeSidePx, "height", size);
}

Status load_realtime(const ConfigTable& t, platform::RealtimeOptions& o) {
  if (auto s = t.reject_unknown({"lock_memory", "priority", "cpus"}); !s) return s;
  for (auto s : {t.get("lock_memory", o.lock_memory), t.get("priority", o.priority)}) {
    if (!s) return s;
  }
  if (auto s = expect(t, o.priority >= 0 && o.priority <= 99, "priority",
                      "0 (the normal scheduler) or a SCHED_FIFO priority 1..99");
      !s) {
    return s;
  }
  auto cpus = t.table("cpus");
  if (!cpus) return platform::make_error("{}", cpus.message());
  for (const auto& role : cpus->keys()) {
    if (std::ranges::find(platform::kThreadRoles, role) == std::end(platform::kThreadRoles)) {
      return platform::make_error("{}: key '{}': no such thread; expected one of {}", cpus->where(role),
                                  cpus->path(role), fmt::join(platform::kThreadRoles, ", "));
    }
    std::vector<double> numbers;
    if (auto s = cpus->get(role, numbers); !s) return s;
    const bool whole = !numbers.empty() && std::ranges::all_of(numbers, [](double n) {
      return n >= 0 && n < 1024 && n == static_cast<double>(static_cast<int>(n));
    });
    if (auto s = expect(*cpus, whole, role, "a list of CPU numbers, e.g. [0] or [0, 1]"); !s) return s;
    auto& list = o.cpus[role];
    for (double n : numbers) list.push_back(static_cast<int>(n));
  }
  return {};
}

Status load_all(const ConfigTable& root, PipelineOptions& o) {
  // [cameras] and [can] are the vehicle's devices, read by drivers/device/open_devices.h.
  if (auto s = root.reject_unknown({"pipeline", "keyframes", "match", "confidence", "verification", "models",
                                    "events", "odometry", "lens", "realtime", "cameras", "can"});
      !s) {
    return s;
  }
  auto section = [&](std::string_view key, auto&& load) -> Status {
    auto table = root.table(key);
    if (!table) return platform::make_error("{}", table.message());
    return load(*table);
  };
  if (auto s = section("pipeline", [&](const ConfigTable& t) { return load_pipeline_section(t, o); }); !s) return s;
  if (auto s = section("keyframes", [&](const ConfigTable& t) { return load_options(t, o.keyframes); }); !s) {
    return s;
  }
  if (auto s = section("match", [&](const ConfigTable& t) { return load_match(t, o.match); }); !s) return s;
  if (auto s = section("confidence", [&](const ConfigTable& t) { return load_options(t, o.confidence); }); !s) {
    return s;
  }
  if (auto s = section("verification", [&](const ConfigTable& t) { return load_options(t, o.verification); });
      !s) {
    return s;
  }
  if (auto s = section("models", [&](const ConfigTable& t) { return load_models(t, o.models); }); !s) return s;
  if (auto s = section("events", [&](const ConfigTable& t) { return load_events(t, o.events); }); !s) return s;
  if (auto s = section("lens", [&](const ConfigTable& t) { return load_lens(t, o.lens); }); !s) return s;
  if (auto s = section("realtime", [&](const ConfigTable& t) { return load_realtime(t, o.realtime); }); !s) {
    return s;
  }
  return section("odometry",
                 [&](const ConfigTable& t) { return drivers::odometry::load_options(t, o.odometry); });
}

}  // namespace

namespace {

platform::Result<PipelineOptions> options_from(platform::Result<platform::Config> config,
                                               const std::string& base_dir) {
  if (!config) return config.error();
  PipelineOptions options;
  if (auto s = load_all(config->root(), options); !s) return s.error();
  options.models.place = resolve(base_dir, options.models.place);
  options.models.pose = resolve(base_dir, options.models.pose);
  options.map = resolve(base_dir, options.map);
  options.rig = resolve(base_dir, options.rig);
  options.events.file = resolve(base_dir, options.events.file);
  return options;
}

}  // namespace

platform::Result<PipelineOptions> parse_pipeline_config(std::string_view text, const std::string& source,
                                                        const std::string& base_dir) {
  return options_from(platform::Config::parse(text, source), base_dir);
}

platform::Result<PipelineOptions> load_pipeline_config(const std::string& path) {
  const auto base = std::filesystem::path(path).parent_path().string();
  return options_from(platform::Config::load_file(path), base.empty() ? "." : base);
}

platform::QueuePolicy queue_policy(QueueMode mode, bool as_fast_as_possible) {
  switch (mode) {
    case QueueMode::kBlock: return platform::QueuePolicy::kBlock;
    case QueueMode::kDropOldest: return platform::QueuePolicy::kDropOldest;
    case QueueMode::kAuto: break;
  }
  return as_fast_as_possible ? platform::QueuePolicy::kBlock : platform::QueuePolicy::kDropOldest;
}

std::string describe(const PipelineOptions& o) {
  return fmt::format(
      "pipeline: camera={} latency_budget_ms={} queue_capacity={} map='{}'\n"
      "keyframes: spacing_m={}\n"
      "match: exclude_recent_m={} min_database={}\n"
      "{}\n"
      "{}\n"
      "models: place='{}' pose='{}' engine={} threads={}\n"
      "events: file='{}' stdout={} udp='{}' stats_interval_s={}\n"
      "odometry: stale_timeout_ms={} signals={}\n"
      "lens: undistort={} hfov_deg={} size={}x{} (fisheye cameras only; 0: the fisheye's)\n"
      "{}",
      o.camera, o.latency_budget_ms, o.queue_capacity, o.map, o.keyframes.spacing_m, o.match.exclude_recent_m,
      o.match.min_database, pipeline::describe(o.confidence), pipeline::describe(o.verification),
      o.models.place, o.models.pose, o.models.engine.kind, o.models.engine.threads, o.events.file,
      o.events.to_stdout, o.events.udp, o.events.stats_interval_s,
      platform::ns_to_ms(o.odometry.options.stale_timeout_ns),
      o.odometry.signals.empty() ? "from the recording" : std::to_string(o.odometry.signals.size()),
      o.lens.mode, o.lens.hfov_deg, o.lens.width, o.lens.height, platform::describe(o.realtime));
}

}  // namespace retrace::pipeline
