// `retrace replay RECORDING [--config FILE] [--model FILE] [--pose-model FILE] [--events FILE]
//                  [--map FILE] [--fast] [--stepped] [--trace FILE]`
// With a place model (from --config or --model) it runs the loop-closure pipeline on the recording
// through the replay devices, exactly as on the vehicle, and prints loop closures per direction and
// the latency table (`retrace eval loop` scores the events file and draws the trajectory). Without one it only plays the devices and reports what came out (frames, CAN,
// odometry): a check of a recording before anything else reads it.
#include <atomic>
#include <cstdio>
#include <mutex>
#include <thread>

#include <fmt/format.h>

#include "drivers/can/odometry/odometry.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_devices.h"
#include "pipeline/pipeline.h"
#include "platform/log.h"
#include "tools/retrace/commands.h"

namespace retrace::tools {
namespace {

using drivers::ReadStatus;

struct ReplayArgs {
  std::string recording;
  std::string config;
  std::string model;
  std::string pose_model;
  std::string engine;
  std::string events;
  std::string map;
  std::string trace;
  bool fast = false;
  bool stepped = false;
};

drivers::replay::ReplayOptions replay_options(bool fast) {
  drivers::replay::ReplayOptions options;
  options.mode =
      fast ? drivers::ReplayClock::Mode::kAsFastAsPossible : drivers::ReplayClock::Mode::kRecordedPace;
  return options;
}

// --- Devices only ---------------------------------------------------------------------------------

struct CameraStats {
  std::uint64_t frames = 0;
  std::uint64_t errors = 0;
};

int run_devices(const drivers::recording::Recording& recording, const std::string& directory, bool fast) {
  auto log = platform::logger("replay");
  const auto& info = recording.info();
  const drivers::odometry::OdometryOptions odometry_options;
  auto decoder = drivers::odometry::OdometryDecoder::create(info.can_signals, odometry_options);
  if (!decoder) {
    // The recording itself is valid (a camera-only run has no signals); replay it without odometry.
    log->warn("{}/recording.yaml: no odometry: {}", directory, decoder.message());
  }
  const auto options = replay_options(fast);
  drivers::replay::ReplayDevices devices(recording, options);
  log->info("replaying {} ('{}'): {} cameras, {} frames, {} CAN frames, {}", directory, info.name,
            info.cameras.size(), recording.frames().size(), recording.can_frames().size(),
            drivers::to_string(options.mode));

  // The timeout only bounds how long a read blocks, so a stuck device would still be noticed.
  constexpr platform::TimeNs kTimeout = 200 * platform::kNsPerMs;
  std::vector<CameraStats> camera_stats(devices.cameras().size());
  std::vector<std::uint64_t> can_counts(devices.buses().size(), 0);
  std::mutex odometry_mutex;  // guards decoder: fed by every bus thread
  const platform::TimeNs wall_start = platform::now_ns();
  devices.clock().start();
  {
    std::vector<std::jthread> threads;
    for (std::size_t i = 0; i < devices.cameras().size(); ++i) {
      threads.emplace_back([&, i] {
        auto& camera = *devices.cameras()[i];
        drivers::Frame frame;
        while (true) {
          const auto result = camera.read(frame, kTimeout);
          if (result.status == ReadStatus::kEndOfStream) break;
          if (result.status == ReadStatus::kOk) ++camera_stats[i].frames;
          if (result.status == ReadStatus::kError) {
            ++camera_stats[i].errors;
            log->warn("camera {}: {} (skipped)", camera.name(), result.message);
          }
        }
      });
    }
    for (std::size_t i = 0; i < devices.buses().size(); ++i) {
      threads.emplace_back([&, i] {
        auto& [interface, bus] = devices.buses()[i];
        drivers::CanFrame frame;
        while (true) {
          const auto result = bus->read(frame, kTimeout);
          if (result.status == ReadStatus::kEndOfStream) break;
          if (result.status != ReadStatus::kOk) continue;
          ++can_counts[i];
          if (decoder) {
            std::lock_guard lock(odometry_mutex);
            decoder->add(frame, interface);
          }
        }
      });
    }
  }  // jthreads join here
  const double wall_s = platform::ns_to_seconds(platform::now_ns() - wall_start);

  platform::TimeNs first = 0;
  platform::TimeNs last = 0;
  if (!recording.frames().empty()) {
    first = recording.frames().front().t_ns;
    last = recording.frames().back().t_ns;
  }
  if (!recording.can_frames().empty()) {
    const auto& can = recording.can_frames();
    first = recording.frames().empty() ? can.front().t_ns : std::min(first, can.front().t_ns);
    last = std::max(last, can.back().t_ns);
  }

  std::printf("recording: %s\n", directory.c_str());
  std::printf("mode: %s\n", drivers::to_string(options.mode));
  std::uint64_t errors = 0;
  for (std::size_t i = 0; i < camera_stats.size(); ++i) {
    std::printf("camera %s: %llu frames, %llu errors skipped\n", info.cameras[i].name.c_str(),
                static_cast<unsigned long long>(camera_stats[i].frames),
                static_cast<unsigned long long>(camera_stats[i].errors));
    errors += camera_stats[i].errors;
  }
  std::uint64_t can_total = 0;
  for (std::size_t i = 0; i < can_counts.size(); ++i) {
    std::printf("CAN %s: %llu frames\n", devices.buses()[i].interface.c_str(),
                static_cast<unsigned long long>(can_counts[i]));
    can_total += can_counts[i];
  }
  std::printf("CAN frames: %llu\n", static_cast<unsigned long long>(can_total));
  if (decoder) {
    std::printf("travelled distance: %.3f m\n", decoder->total_distance_m());
    std::printf("wheel-speed frames: %llu, stale intervals: %zu\n",
                static_cast<unsigned long long>(decoder->counters().speed_frames),
                decoder->stale_intervals().size());
    for (const auto& gap : decoder->stale_intervals()) {
      log->warn("{} stale from {:.3f} s to {:.3f} s", gap.role, platform::ns_to_seconds(gap.from_ns),
                platform::ns_to_seconds(gap.to_ns));
    }
  } else {
    std::printf("travelled distance: n/a (no CAN odometry signal in recording.yaml)\n");
  }
  std::printf("duration: %.3f s (played in %.3f s)\n", platform::ns_to_seconds(last - first), wall_s);
  std::printf("errors skipped: %llu\n", static_cast<unsigned long long>(errors));
  return 0;
}

// --- The pipeline -----------------------------------------------------------------------------------

// A loop closure agrees with ground truth when the two cameras were within this distance. It is the
// place-recognition positive radius of `retrace eval` (docs/evaluation.md), so the numbers compare.
constexpr double kTruthRadiusM = 5.0;

struct TruthCheck {
  bool known = false;
  double distance_m = 0;
};

TruthCheck check_truth(const drivers::recording::Recording& recording, const pipeline::LoopClosureEvent& closure) {
  if (!recording.has_groundtruth()) return {};
  auto a = recording.groundtruth().at(closure.query.t_ns);
  auto b = recording.groundtruth().at(closure.match.t_ns);
  if (!a || !b) return {};
  return {true, (a->t - b->t).norm()};
}

void print_summary(const drivers::recording::Recording& recording, const pipeline::RunSummary& s,
                   double wall_s) {
  std::printf("frames: %llu (%llu unreadable, %llu without odometry)\n", static_cast<unsigned long long>(s.frames),
              static_cast<unsigned long long>(s.frame_errors), static_cast<unsigned long long>(s.odometry_unavailable));
  std::printf("travelled distance: %.1f m\n", s.distance_m);
  std::printf("keyframes: %llu (%llu from earlier sessions in the map, %llu failed to encode)\n",
              static_cast<unsigned long long>(s.keyframes), static_cast<unsigned long long>(s.preloaded_keyframes),
              static_cast<unsigned long long>(s.encode_errors));
  struct Count {
    std::uint64_t accepted = 0, rejected = 0, accepted_true = 0, checked = 0;
  };
  std::map<std::string, Count> by_direction;
  for (const auto& c : s.closures) {
    auto& count = by_direction[std::string(pipeline::to_string(c.direction))];
    (c.accepted ? count.accepted : count.rejected)++;
    const auto truth = check_truth(recording, c);
    if (c.accepted && truth.known) {
      ++count.checked;
      if (truth.distance_m <= kTruthRadiusM) ++count.accepted_true;
    }
  }
  std::printf("loop closures (candidates above tau, after neighbour confidence sharing):\n");
  for (const auto& [direction, count] : by_direction) {
    std::printf("  %-9s accepted %llu, rejected %llu", direction.c_str(), static_cast<unsigned long long>(count.accepted),
                static_cast<unsigned long long>(count.rejected));
    if (count.checked > 0) {
      std::printf("; %llu of %llu accepted within %.0f m of ground truth", static_cast<unsigned long long>(count.accepted_true),
                  static_cast<unsigned long long>(count.checked), kTruthRadiusM);
    }
    std::printf("\n");
  }
  if (by_direction.empty()) std::printf("  none\n");
  std::printf("deadline misses: %llu, dropped: %llu, sink failures: %llu\n",
              static_cast<unsigned long long>(s.deadline_misses), static_cast<unsigned long long>(s.dropped),
              static_cast<unsigned long long>(s.sink_failures));
  for (const auto& line : s.queue_report) std::printf("queue %s\n", line.c_str());
  std::printf("latency per keyframe:\n%s", platform::format_table(s.latency).c_str());
  std::printf("played in %.1f s\n", wall_s);
}

int run_pipeline(const drivers::recording::Recording& recording, const ReplayArgs& args) {
  auto log = platform::logger("replay");
  pipeline::PipelineOptions options;
  if (!args.config.empty()) {
    auto loaded = pipeline::load_pipeline_config(args.config);
    if (!loaded) {
      std::fprintf(stderr, "retrace replay: %s\n", loaded.message().c_str());
      return 1;
    }
    options = std::move(*loaded);
  }
  // Flags override the config file.
  if (!args.model.empty()) options.models.place = args.model;
  if (!args.pose_model.empty()) options.models.pose = args.pose_model;
  if (!args.engine.empty()) options.models.engine.kind = args.engine;
  if (!args.events.empty()) options.events.file = args.events;
  if (!args.map.empty()) options.map = args.map;
  if (options.session_name.empty()) options.session_name = recording.info().name;
  log->info("{}", pipeline::describe(options));

  auto pipeline = pipeline::Pipeline::create(options);
  if (!pipeline) {
    std::fprintf(stderr, "retrace replay: %s\n", pipeline.message().c_str());
    return 1;
  }
  log->info("engines: {}", (*pipeline)->describe_engines());

  drivers::replay::ReplayDevices devices(recording, replay_options(args.fast));
  pipeline::RunInputs inputs;
  for (auto& camera : devices.cameras()) inputs.cameras.push_back(camera.get());
  for (auto& bus : devices.buses()) inputs.buses.emplace_back(bus.interface, bus.bus.get());
  inputs.signals = recording.info().can_signals;
  inputs.as_fast_as_possible = args.fast;
  inputs.name = options.session_name;
  inputs.trace_file = args.trace;

  const auto wall_start = platform::now_ns();
  devices.clock().start();
  auto summary = (*pipeline)->run(inputs, args.stepped ? pipeline::RunMode::kStepped : pipeline::RunMode::kThreaded);
  if (!summary) {
    std::fprintf(stderr, "retrace replay: %s\n", summary.message().c_str());
    return 1;
  }
  std::printf("recording: %s\n", args.recording.c_str());
  std::printf("mode: %s, %s\n", drivers::to_string(replay_options(args.fast).mode),
              args.stepped ? "stepped" : "threaded");
  print_summary(recording, *summary, platform::ns_to_seconds(platform::now_ns() - wall_start));
  return 0;
}

int run_replay(const ReplayArgs& args) {
  auto recording = drivers::recording::Recording::open(args.recording);
  if (!recording) {
    std::fprintf(stderr, "retrace replay: %s\n", recording.message().c_str());
    return 1;
  }
  if (args.config.empty() && args.model.empty()) return run_devices(*recording, args.recording, args.fast);
  return run_pipeline(*recording, args);
}

}  // namespace

void add_replay_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand(
      "replay",
      "Replay a recording through the loop-closure pipeline (with a model), or just through the devices");
  auto args = std::make_shared<ReplayArgs>();
  cmd->add_option("RECORDING", args->recording, "Recording folder (with recording.yaml)")->required();
  cmd->add_option("--config", args->config, "Pipeline config (TOML, docs/configuration.md)");
  cmd->add_option("--model", args->model, "Place-recognition model file (overrides [models] place)");
  cmd->add_option("--pose-model", args->pose_model, "Pose regressor model file (overrides [models] pose)");
  cmd->add_option("--engine", args->engine, "Inference engine kind (overrides [models] engine)");
  cmd->add_option("--events", args->events, "Append events as JSON lines to this file (overrides [events] file)");
  cmd->add_option("--map", args->map, "SQLite map file: relocalise against earlier sessions, store this one");
  cmd->add_option("--trace", args->trace, "Write a Chrome trace-event JSON file (opens in Perfetto)");
  cmd->add_flag("--fast", args->fast, "Play as fast as possible, with backpressure (reproducible events)");
  cmd->add_flag("--stepped", args->stepped, "Run every stage on one thread, in time order (deterministic)");
  cmd->callback([&exit_code, args] { exit_code = run_replay(*args); });
}

}  // namespace retrace::tools
