// `retrace replay RECORDING [--fast]`: plays a recording through the replay devices exactly as the
// pipeline will consume them (one thread per camera, one per CAN interface, one shared clock), decodes
// the odometry, and prints what came out. Later issues put the pipeline behind the same devices.
#include <atomic>
#include <cstdio>
#include <mutex>
#include <thread>

#include "drivers/can/odometry/odometry.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_devices.h"
#include "platform/log.h"
#include "tools/retrace/commands.h"

namespace retrace::tools {
namespace {

using drivers::ReadStatus;

struct CameraStats {
  std::uint64_t frames = 0;
  std::uint64_t errors = 0;
};

int run_replay(const std::string& directory, bool fast) {
  auto log = platform::logger("replay");
  auto recording = drivers::recording::Recording::open(directory);
  if (!recording) {
    std::fprintf(stderr, "retrace replay: %s\n", recording.message().c_str());
    return 1;
  }
  const auto& info = recording->info();
  const drivers::odometry::OdometryOptions odometry_options;
  auto decoder = drivers::odometry::OdometryDecoder::create(info.can_signals, odometry_options);
  if (!decoder) {
    // The recording itself is valid (a camera-only run has no signals); replay it without odometry.
    log->warn("{}/recording.yaml: no odometry: {}", directory, decoder.message());
  }

  drivers::replay::ReplayOptions options;
  options.mode =
      fast ? drivers::ReplayClock::Mode::kAsFastAsPossible : drivers::ReplayClock::Mode::kRecordedPace;
  drivers::replay::ReplayDevices devices(*recording, options);
  log->info("replaying {} ('{}'): {} cameras, {} frames, {} CAN frames, {}", directory, info.name,
            info.cameras.size(), recording->frames().size(), recording->can_frames().size(),
            drivers::to_string(options.mode));
  log->info("options: mode={}, camera.pool_buffers={}, odometry.stale_timeout_ms={}",
            drivers::to_string(options.mode), options.camera.pool_buffers,
            platform::ns_to_ms(odometry_options.stale_timeout_ns));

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
  if (!recording->frames().empty()) {
    first = recording->frames().front().t_ns;
    last = recording->frames().back().t_ns;
  }
  if (!recording->can_frames().empty()) {
    const auto& can = recording->can_frames();
    first = recording->frames().empty() ? can.front().t_ns : std::min(first, can.front().t_ns);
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

}  // namespace

void add_replay_command(CLI::App& app, int& exit_code) {
  auto* cmd =
      app.add_subcommand("replay", "Play a recording through the replay devices and decode its odometry");
  auto directory = std::make_shared<std::string>();
  auto fast = std::make_shared<bool>(false);
  cmd->add_option("RECORDING", *directory, "Recording folder (with recording.yaml)")->required();
  cmd->add_flag("--fast", *fast, "Play as fast as possible instead of at the recorded pace");
  cmd->callback([&exit_code, directory, fast] { exit_code = run_replay(*directory, *fast); });
}

}  // namespace retrace::tools
