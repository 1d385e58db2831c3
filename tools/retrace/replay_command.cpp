// `retrace replay RECORDING [--config FILE] [--model FILE] [--pose-model FILE] [--events FILE]
//                  [--map FILE] [--fast] [--stepped] [--trace FILE]`, and
// `retrace bench pipeline RECORDING [...] [--repeat N] [--out DIR]`, the same replay measured
// (latency, and resident memory against the keyframe database's growth).
// With a place model (from --config or --model) it runs the loop-closure pipeline on the recording
// through the replay devices, exactly as on the vehicle, and prints loop closures per direction and
// the latency table (`retrace eval loop` scores the events file and draws the trajectory). Without one it
// only plays the devices and reports what came out (frames, CAN, odometry): a check of a recording before
// anything else reads it.
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "drivers/can/odometry/odometry.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_devices.h"
#include "pipeline/pipeline.h"
#include "platform/log.h"
#include "tools/eval/closure_truth.h"
#include "tools/retrace/commands.h"
#include "tools/retrace/pipeline_setup.h"
#include "tools/retrace/script_path.h"
#include "tools/retrace/interference.h"
#include "tools/retrace/stop_signals.h"

namespace retrace::tools {
namespace {

using drivers::ReadStatus;

struct ReplayArgs {
  std::string recording;
  PipelineFlags pipeline;
  bool fast = false;
  bool stepped = false;
  int repeat = 1;  // bench pipeline: passes of the recording, back to back
  bool alone = true;  // bench pipeline: also the same work alone (a stepped replay), step by step
  int interference = 0;  // bench pipeline: then the same run again with so many busy workers beside it
  // A measuring pass (bench pipeline's "alone"): no run summary, and nothing written but the
  // events file (no map, no trace, no stdout or UDP events), whatever the config names.
  bool quiet = false;
};

drivers::replay::ReplayOptions replay_options(bool fast, int passes = 1) {
  drivers::replay::ReplayOptions options;
  options.mode =
      fast ? drivers::ReplayClock::Mode::kAsFastAsPossible : drivers::ReplayClock::Mode::kRecordedPace;
  options.passes = passes;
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

  fmt::print("recording: {}\n", directory);
  fmt::print("mode: {}\n", drivers::to_string(options.mode));
  std::uint64_t errors = 0;
  for (std::size_t i = 0; i < camera_stats.size(); ++i) {
    fmt::print("camera {}: {} frames, {} errors skipped\n", info.cameras[i].name, camera_stats[i].frames,
               camera_stats[i].errors);
    errors += camera_stats[i].errors;
  }
  std::uint64_t can_total = 0;
  for (std::size_t i = 0; i < can_counts.size(); ++i) {
    fmt::print("CAN {}: {} frames\n", devices.buses()[i].interface, can_counts[i]);
    can_total += can_counts[i];
  }
  fmt::print("CAN frames: {}\n", can_total);
  if (decoder) {
    fmt::print("travelled distance: {:.3f} m\n", decoder->total_distance_m());
    fmt::print("wheel-speed frames: {}, stale intervals: {}\n", decoder->counters().speed_frames,
               decoder->stale_intervals().size());
    for (const auto& gap : decoder->stale_intervals()) {
      log->warn("{} stale from {:.3f} s to {:.3f} s", gap.role, platform::ns_to_seconds(gap.from_ns),
                platform::ns_to_seconds(gap.to_ns));
    }
  } else {
    fmt::print("travelled distance: n/a (no CAN odometry signal in recording.yaml)\n");
  }
  fmt::print("duration: {:.3f} s (played in {:.3f} s)\n", platform::ns_to_seconds(last - first), wall_s);
  fmt::print("errors skipped: {}\n", errors);
  return 0;
}

// --- The pipeline -----------------------------------------------------------------------------------

// Ground truth covers one pass: times of later passes (--repeat) are mapped back into it. A closure
// is judged by the rules every command shares (tools/eval/closure_truth.h): the view-overlap rule, as
// the training data is chosen (docs/mining.md), and the pose rule on its relative_pose.
TruthCheck check_truth(const drivers::recording::Recording& recording,
                       drivers::replay::ReplayDevices& devices, const pipeline::LoopClosureEvent& closure,
                       const eval::ClosureTruthOptions& rules) {
  if (!recording.has_groundtruth()) return {};
  auto hfov = eval::groundtruth_hfov(recording.info());
  if (!hfov) return {};
  const auto origin = devices.clock().origin_ns();
  auto rig = eval::cameras_in_groundtruth_frame(recording.info());
  if (!rig) return {};
  auto a = recording.groundtruth().at(devices.passes().in_first_pass(closure.query.t_ns, origin));
  auto b = recording.groundtruth().at(devices.passes().in_first_pass(closure.match.t_ns, origin));
  if (!a || !b) return {};
  // Ground truth is one camera's; a rig's views are composed with their extrinsics.
  const auto query = eval::view_pose(*a, closure.query.camera, *rig);
  const auto match = eval::view_pose(*b, closure.match.camera, *rig);
  if (!query || !match) return {};
  const eval::ClosureTruth t = eval::judge_closure(closure, *query, *match, *hfov, rules);
  return {t.has_truth, t.view_overlap_ok, t.has_pose, t.pose_ok, t.direction_labelled, t.direction_label_ok};
}

// Runs the pipeline over the recording and prints the summary; `options_out` receives the
// effective options (bench pipeline reads the latency budget from them).
platform::Result<pipeline::RunSummary> replay_pipeline(const drivers::recording::Recording& recording,
                                                       const ReplayArgs& args,
                                                       pipeline::PipelineOptions* options_out = nullptr) {
  auto options = pipeline_options(args.pipeline, recording.info().name);
  if (!options) return options.error();
  if (args.quiet) {
    options->map.clear();
    options->events.to_stdout = false;
    options->events.udp.clear();
    options->events.udp_host.clear();
  }
  if (options_out != nullptr) *options_out = *options;
  auto pipeline = create_pipeline(*options, "replay");
  if (!pipeline) return pipeline.error();

  drivers::replay::ReplayDevices devices(recording, replay_options(args.fast, args.repeat));
  pipeline::RunInputs inputs;
  for (auto& camera : devices.cameras()) inputs.cameras.push_back(camera.get());
  for (auto& bus : devices.buses()) inputs.buses.emplace_back(bus.interface, bus.bus.get());
  inputs.signals = recording.info().can_signals;
  auto calibration = recording.info();
  if (auto s = pipeline::undistort_fisheye_cameras(options->lens, calibration, inputs); !s) return s.error();
  if (auto why = pipeline::use_recording_rig(calibration, options->camera, inputs); !why.empty()) {
    platform::logger("replay")->info("no stereo depth for verification: {}", why);
  }
  inputs.as_fast_as_possible = args.fast;
  inputs.name = options->session_name;
  inputs.trace_file = args.pipeline.trace;

  // Ctrl-C ends the replay early with the summary of what ran.
  StopSignals signals([&](int) { (*pipeline)->request_stop(); });
  const auto wall_start = platform::now_ns();
  devices.clock().start();
  auto summary = (*pipeline)->run(inputs, args.stepped ? pipeline::RunMode::kStepped : pipeline::RunMode::kThreaded);
  if (!summary) return summary.error();
  if (args.quiet) return summary;
  fmt::print("recording: {}\n", args.recording);
  fmt::print("mode: {}, {}", drivers::to_string(replay_options(args.fast).mode),
             args.stepped ? "stepped" : "threaded");
  if (args.repeat > 1)
    fmt::print(", {} passes of {:.1f} s", args.repeat, platform::ns_to_seconds(devices.passes().period_ns));
  fmt::print("\n");
  if (args.fast) {
    fmt::print("(--fast: keyframes wait in the queues by design, so capture_to_event below is not a latency "
               "figure; the recorded pace is: drop --fast)\n");
  }
  const eval::ClosureTruthOptions rules;
  print_run_summary(
      *summary, platform::ns_to_seconds(platform::now_ns() - wall_start),
      [&](const pipeline::LoopClosureEvent& closure) { return check_truth(recording, devices, closure, rules); },
      {eval::describe_view_overlap_rule(rules), eval::describe_pose_rule(rules)});
  return summary;
}

int run_pipeline(const drivers::recording::Recording& recording, const ReplayArgs& args) {
  auto summary = replay_pipeline(recording, args);
  if (!summary) {
    fmt::print(stderr, "retrace replay: {}\n", summary.message());
    return 1;
  }
  return lost_exit_code(*summary, "retrace replay");
}

// --- bench pipeline ---------------------------------------------------------------------------------

double mib(double bytes) { return bytes / (1024.0 * 1024.0); }

// Resident memory over the run against the keyframe database: "memory flat except the database"
// reads as growth per keyframe close to the database's bytes per keyframe.
nlohmann::json memory_json(const pipeline::RunSummary& summary) {
  const auto& m = summary.memory;
  return {{"samples", m.samples},
          {"rss_start_bytes", m.start_bytes},
          {"rss_peak_bytes", m.peak_bytes},
          {"rss_end_bytes", m.end_bytes},
          {"keyframes", summary.keyframes_emitted},
          {"growth_bytes_per_keyframe", m.growth_bytes_per_count},
          {"database_bytes_per_keyframe", summary.database_bytes_per_keyframe}};
}

void print_memory(const pipeline::RunSummary& summary) {
  const auto& m = summary.memory;
  if (m.samples == 0) {
    fmt::print("memory: not sampled (/proc/self/statm unreadable)\n");
    return;
  }
  fmt::print(
      "memory (resident, {} samples): start {:.1f} MiB, peak {:.1f} MiB, end {:.1f} MiB; growth {:.0f} B per "
      "keyframe "
      "(least squares over {} keyframes), keyframe database {} B per keyframe\n",
      m.samples, mib(static_cast<double>(m.start_bytes)), mib(static_cast<double>(m.peak_bytes)),
      mib(static_cast<double>(m.end_bytes)), m.growth_bytes_per_count, summary.keyframes_emitted,
      summary.database_bytes_per_keyframe);
}

// The p50 of each step of the run beside the same step alone, and their ratio: where the time
// goes, and how far each step is from what it costs by itself.
std::string format_against_alone(const platform::LatencyReport& run, const platform::LatencyReport& alone) {
  auto p50 = [](const platform::LatencyReport& r, const std::string& stage) -> std::optional<double> {
    for (const auto& [name, s] : r.stages)
      if (name == stage && s.count > 0) return s.p50_ms;
    return std::nullopt;
  };
  std::string out =
      "where the time goes, p50 ms: this run against the same work alone (a stepped replay, one stage at a "
      "time)\nstep                    run    alone   run/alone\n";
  for (const char* step : {"encode", "encode.place", "encode.pose", "encode.thumbnail", "encode.geometry",
                           "encode.structure", "encode.structure_wait", "encode.views", "match", "verify",
                           "regress"}) {
    const auto a = p50(run, step), b = p50(alone, step);
    if (!a || !b) continue;
    out += fmt::format("{:<18} {:>9.2f} {:>8.2f} {:>10}\n", step, *a, *b,
                       *b > 0.005 ? fmt::format("{:.2f}", *a / *b) : std::string("-"));
  }
  return out;
}

// The run under load beside the same run idle: capture-to-event and the steps that matter, with
// the ratio the goal is stated in (p99 under load at most 2x idle, within the budget).
std::string format_against_idle(const platform::LatencyReport& idle, const platform::LatencyReport& loaded,
                                int workers, bool fast) {
  auto find = [](const platform::LatencyReport& r, std::string_view stage) -> platform::LatencySummary {
    for (const auto& [name, s] : r.stages)
      if (name == stage) return s;
    return {};
  };
  std::string out = fmt::format(
      "under interference: {} busy worker process(es) beside the same run, ms\n"
      "step                 idle p50  idle p99  load p50  load p99  p99 load/idle\n",
      workers);
  if (fast) out += "(--fast: capture_to_event includes the queues' waits by design; not a latency figure)\n";
  for (std::string_view step : {platform::LatencyProfile::kCaptureToEvent, std::string_view("encode"),
                                std::string_view("encode.place"), std::string_view("encode.structure"),
                                std::string_view("verify"), std::string_view("match")}) {
    const auto a = find(idle, step), b = find(loaded, step);
    if (a.count == 0 || b.count == 0) continue;
    out += fmt::format("{:<20} {:>9.2f} {:>9.2f} {:>9.2f} {:>9.2f} {:>14.2f}\n", step, a.p50_ms, a.p99_ms, b.p50_ms,
                       b.p99_ms, a.p99_ms > 0 ? b.p99_ms / a.p99_ms : 0.0);
  }
  out += fmt::format("deadline misses: idle {} of {}, under load {} of {}\n", idle.deadline_misses, idle.events,
                     loaded.deadline_misses, loaded.events);
  return out;
}

int run_bench_pipeline(ReplayArgs args, const std::string& out) {
  auto log = platform::logger("bench");
  auto recording = drivers::recording::Recording::open(args.recording);
  if (!recording) {
    fmt::print(stderr, "retrace bench pipeline: {}\n", recording.message());
    return 1;
  }
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) {
    fmt::print(stderr, "retrace bench pipeline: {}: cannot create: {}\n", out, ec.message());
    return 1;
  }
  args.pipeline.events = out + "/events.jsonl";
  args.pipeline.trace = out + "/trace.json";
  pipeline::PipelineOptions options;
  auto summary = replay_pipeline(*recording, args, &options);
  if (!summary) {
    fmt::print(stderr, "retrace bench pipeline: {}\n", summary.message());
    return 1;
  }
  auto report = nlohmann::json::parse(platform::to_json(summary->latency));
  report["memory"] = memory_json(*summary);
  report["repeat"] = args.repeat;
  report["camera_dropped"] = summary->camera_dropped;  // frames lost for want of a buffer (paced)
  report["rig_cameras"] = nlohmann::json::array();
  for (const auto& c : summary->rig_cameras) {
    report["rig_cameras"].push_back({{"camera", c.camera},
                                     {"name", c.name},
                                     {"frame_errors", c.frame_errors},
                                     {"camera_dropped", c.camera_dropped},
                                     {"keyframes_without", c.keyframes_without}});
  }
  print_memory(*summary);
  if (args.alone) {
    // The same work alone: a stepped replay runs one stage at a time on one thread, nothing beside
    // it, as fast as it can; its per-step times are what the run's steps would take without the
    // other stages competing for the cores (issue 30: each stage against its floor).
    ReplayArgs alone = args;
    alone.fast = true;
    alone.stepped = true;
    alone.quiet = true;
    alone.repeat = 1;
    alone.pipeline.events = out + "/alone-events.jsonl";
    alone.pipeline.trace.clear();
    std::filesystem::remove(alone.pipeline.events, ec);
    auto by_itself = replay_pipeline(*recording, alone);
    if (!by_itself) {
      fmt::print(stderr, "retrace bench pipeline: the stepped pass: {}\n", by_itself.message());
      return 1;
    }
    fmt::print("{}", format_against_alone(summary->latency, by_itself->latency));
    report["alone"] = nlohmann::json::parse(platform::to_json(by_itself->latency));
  }
  if (args.interference > 0) {
    // The same run again, paced as the first, with busy processes beside it: what a vehicle
    // computer's other work does to the latency (issue 30).
    ReplayArgs loaded = args;
    loaded.quiet = true;
    loaded.pipeline.events = out + "/interference-events.jsonl";
    loaded.pipeline.trace.clear();
    std::filesystem::remove(loaded.pipeline.events, ec);
    auto workers = Interference::start(args.interference);
    if (!workers) {
      fmt::print(stderr, "retrace bench pipeline: {}\n", workers.message());
      return 1;
    }
    auto under_load = replay_pipeline(*recording, loaded);
    const double worker_cpu_s = workers->stop();
    if (!under_load) {
      fmt::print(stderr, "retrace bench pipeline: the run under interference: {}\n", under_load.message());
      return 1;
    }
    fmt::print("{}", format_against_idle(summary->latency, under_load->latency, args.interference, args.fast));
    report["interference"] = nlohmann::json::parse(platform::to_json(under_load->latency));
    report["interference"]["workers"] = args.interference;
    report["interference"]["worker_cpu_s"] = worker_cpu_s;
  }
  const std::string json_path = out + "/latency.json";
  {
    std::ofstream f(json_path);
    f << report.dump() << "\n";
    if (!f) {
      fmt::print(stderr, "retrace bench pipeline: {}: write failed\n", json_path);
      return 1;
    }
  }
  const double budget_ms = options.latency_budget_ms;
  const std::string plot = fmt::format("'{}' '{}' '{}' '{}/latency.png' {}", plot_python(), script_path("plot_latency.py"),
                                       args.pipeline.events, out, budget_ms);
  if (std::system(plot.c_str()) != 0) {
    log->warn("could not draw {}/latency.png (needs python3-matplotlib): {}", out, plot);
  }
  fmt::print("latency: {}, distribution {}/latency.png, events {}, trace {} (opens in Perfetto)\n", json_path,
             out, args.pipeline.events, args.pipeline.trace);
  return lost_exit_code(*summary, "retrace bench pipeline");
}

int run_replay(const ReplayArgs& args) {
  auto recording = drivers::recording::Recording::open(args.recording);
  if (!recording) {
    fmt::print(stderr, "retrace replay: {}\n", recording.message());
    return 1;
  }
  if (args.pipeline.config.empty() && args.pipeline.model.empty()) return run_devices(*recording, args.recording, args.fast);
  return run_pipeline(*recording, args);
}

}  // namespace

void add_bench_pipeline_command(CLI::App& bench, int& exit_code) {
  auto* cmd = bench.add_subcommand(
      "pipeline",
      "The whole pipeline on a recording at its recorded pace: per-stage and capture-to-event latency "
      "table, deadline misses, drops, and a plot of the latency distribution");
  auto args = std::make_shared<ReplayArgs>();
  auto out = std::make_shared<std::string>("bench_pipeline");
  args->pipeline.config = config_path("replay.toml");
  cmd->add_option("RECORDING", args->recording, "Recording folder (with recording.yaml)")->required();
  add_pipeline_flags(*cmd, args->pipeline, true);
  cmd->add_flag("--fast", args->fast, "As fast as possible with backpressure, instead of the recorded pace");
  cmd->add_option("--repeat", args->repeat,
                  "Play the recording N times back to back, times shifted so time and distance keep "
                  "increasing (a long run from a short recording)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--out", *out, "Folder for latency.json, latency.png, events.jsonl, trace.json")
      ->capture_default_str();
  cmd->add_option("--interference", args->interference,
                  "Then run again with N busy worker processes beside the pipeline (arithmetic and passes over "
                  "a 32 MiB buffer each) and report latency under that load against idle (latency.json "
                  "\"interference\")")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_flag("!--no-alone", args->alone,
                "Skip the second, stepped pass that measures each step alone (latency.json \"alone\")");
  cmd->callback([&exit_code, args, out] { exit_code = run_bench_pipeline(*args, *out); });
}

void add_replay_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand(
      "replay",
      "Replay a recording through the loop-closure pipeline (with a model), or just through the devices");
  auto args = std::make_shared<ReplayArgs>();
  cmd->add_option("RECORDING", args->recording, "Recording folder (with recording.yaml)")->required();
  add_pipeline_flags(*cmd, args->pipeline, true);
  cmd->add_flag("--fast", args->fast, "Play as fast as possible, with backpressure (reproducible events)");
  cmd->add_flag("--stepped", args->stepped, "Run every stage on one thread, in time order (deterministic)");
  cmd->callback([&exit_code, args] { exit_code = run_replay(*args); });
}

}  // namespace retrace::tools
