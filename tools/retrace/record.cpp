// `retrace record`: configured devices into a recording v1 folder.
#include "tools/retrace/record.h"

#include <filesystem>
#include <mutex>
#include <optional>
#include <thread>

#include <fmt/format.h>
#include <sys/statvfs.h>

#include "drivers/can/odometry/odometry.h"
#include "drivers/recording/recording.h"
#include "pipeline/pipeline_config.h"
#include "platform/bounded_queue.h"
#include "platform/log.h"

namespace retrace::tools {
namespace {

using drivers::ReadStatus;
using platform::TimeNs;

constexpr TimeNs kReadTimeoutNs = 200 * platform::kNsPerMs;  // how often a reader looks at the stop flag
constexpr TimeNs kDiskCheckNs = platform::kNsPerSecond;

struct FrameItem {
  TimeNs t_ns = 0;
  cv::Mat image;  // a copy: the device's pool buffer goes back at once
};

// Pinhole defaults for a camera the config gives no calibration for: 90 degrees horizontal field
// of view, principal point at the centre. Replay and mining need a valid recording.yaml; the
// numbers are marked as nominal in created_by and meant to be replaced by a calibration.
drivers::recording::CameraCalibration nominal_calibration(const std::string& name, int width, int height) {
  drivers::recording::CameraCalibration c;
  c.name = name;
  c.width = width;
  c.height = height;
  c.fx = c.fy = width / 2.0;
  c.cx = (width - 1) / 2.0;
  c.cy = (height - 1) / 2.0;
  return c;
}

// A device's read loop until `stopping`: items to `deliver`, failed reads counted and logged.
template <typename Item, typename Device, typename Deliver>
void read_until(Device& device, const std::atomic<bool>& stopping, std::uint64_t& faults, Deliver&& deliver) {
  Item item;
  while (!stopping.load()) {
    const auto r = device.read(item, kReadTimeoutNs);
    if (r.status == ReadStatus::kEndOfStream) return;
    if (r.status == ReadStatus::kError) {
      ++faults;
      platform::logger("record")->warn("{}: {}", device.name(), r.message);
    }
    if (r.status == ReadStatus::kOk) deliver(item);
  }
}

}  // namespace

std::uint64_t free_disk_bytes(const std::string& directory) {
  struct statvfs info {};
  if (::statvfs(directory.c_str(), &info) != 0) return 0;
  return static_cast<std::uint64_t>(info.f_bavail) * info.f_frsize;
}

platform::Result<RecordSummary> record(const RecordOptions& options, std::atomic<bool>& stop,
                                       const RecordHooks& hooks) {
  auto log = platform::logger("record");
  auto pipeline_options = pipeline::load_pipeline_config(options.config);
  if (!pipeline_options) return pipeline_options.error();
  auto config = platform::Config::load_file(options.config);
  if (!config) return config.error();
  const auto base = std::filesystem::path(options.config).parent_path().string();
  auto device_config = drivers::device::load_device_config(config->root(), base.empty() ? "." : base);
  if (!device_config) return device_config.error();
  if (device_config->cameras.empty() && device_config->buses.empty()) {
    return platform::make_error("{}: no [cameras.*] or [can.*] sections: nothing to record", options.config);
  }
  if (options.min_free_mb < 0) return platform::make_error("--min-free-mb {}: expected >= 0", options.min_free_mb);
  auto free_bytes = hooks.free_bytes ? hooks.free_bytes : free_disk_bytes;

  // recording.yaml keeps J1939 signals; others stay in the vehicle config, which replay then takes.
  const auto& signals = pipeline_options->odometry.signals;
  std::vector<drivers::recording::CanSignal> recorded_signals;
  for (const auto& signal : signals) {
    if (signal.kind.rfind("j1939_", 0) == 0) {
      recorded_signals.push_back(signal);
    } else {
      log->warn("odometry signal '{}' (kind {}) is not stored in recording.yaml; replay with --config {}",
                signal.role, signal.kind, options.config);
    }
  }
  std::optional<drivers::odometry::OdometryDecoder> decoder;
  if (!signals.empty()) {
    auto created = drivers::odometry::OdometryDecoder::create(signals, pipeline_options->odometry.options);
    if (!created) return platform::make_error("{}: odometry: {}", options.config, created.message());
    decoder.emplace(std::move(*created));
  }

  if (hooks.devices) hooks.devices(*device_config);
  auto devices = drivers::device::open_devices(*device_config);
  if (!devices) return devices.error();
  auto& cameras = (*devices)->cameras();
  auto& buses = (*devices)->buses();

  drivers::recording::RecordingInfo info;
  info.name = std::filesystem::path(options.out).lexically_normal().filename().string();
  if (info.name.empty()) info.name = "recording";
  info.created_by = fmt::format("retrace record --config {} (nominal camera intrinsics)", options.config);
  for (auto& camera : cameras) {
    info.cameras.push_back(nominal_calibration(camera.name, camera.camera->width(), camera.camera->height()));
  }
  info.can_signals = recorded_signals;
  if (!info.cameras.empty()) info.groundtruth_frame = info.cameras.front().name;
  auto writer = drivers::recording::RecordingWriter::create(
      options.out, info, drivers::recording::ImageEncoding::kJpeg, options.jpeg_quality);
  if (!writer) return writer.error();
  const auto min_free = static_cast<std::uint64_t>(options.min_free_mb * 1024.0 * 1024.0);
  if (const auto available = free_bytes(options.out); available < min_free) {
    return platform::make_error("{}: {:.0f} MB free, below --min-free-mb {}", options.out,
                                static_cast<double>(available) / (1024.0 * 1024.0), options.min_free_mb);
  }

  RecordSummary summary;
  summary.odometry = decoder.has_value();
  for (auto& camera : cameras) summary.cameras.push_back({camera.name});
  for (auto& bus : buses) summary.buses.push_back({bus.interface});
  std::mutex writer_mutex;  // guards writer, decoder, write_error and last_can_t
  std::string write_error;
  TimeNs last_can_t = 0;
  std::atomic<bool> stopping{false};
  std::atomic<std::size_t> cameras_running{cameras.size()};
  std::vector<std::unique_ptr<platform::BoundedQueue<FrameItem>>> queues;
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    queues.push_back(std::make_unique<platform::BoundedQueue<FrameItem>>(options.queue_frames,
                                                                         platform::QueuePolicy::kDropOldest));
  }

  const TimeNs start = platform::now_ns();
  (*devices)->start();
  log->info("recording {} camera(s) and {} CAN bus(es) into {}", cameras.size(), buses.size(), options.out);
  {
    std::vector<std::jthread> writers;
    for (std::size_t i = 0; i < cameras.size(); ++i) {
      writers.emplace_back([&, i] {
        TimeNs last_t = -1;
        while (auto item = queues[i]->pop()) {
          if (item->t_ns <= last_t) {  // a device clock that stepped back: keep the file valid
            ++summary.cameras[i].dropped;
            continue;
          }
          std::lock_guard lock(writer_mutex);
          if (auto s = writer->add_frame(static_cast<int>(i), item->t_ns, item->image); !s) {
            if (write_error.empty()) write_error = s.message();
            continue;
          }
          last_t = item->t_ns;
          ++summary.cameras[i].frames;
          if (i == 0) summary.frame_times.push_back(item->t_ns);
        }
      });
    }
    std::vector<std::jthread> readers;
    for (std::size_t i = 0; i < cameras.size(); ++i) {
      readers.emplace_back([&, i] {
        read_until<drivers::Frame>(*cameras[i].camera, stopping, summary.cameras[i].faults, [&](drivers::Frame& frame) {
          queues[i]->push({frame.t_sensor_ns, frame.image().clone()});
          frame.buffer = {};  // back to the driver's pool at once
        });
        cameras_running.fetch_sub(1);
      });
    }
    for (std::size_t i = 0; i < buses.size(); ++i) {
      readers.emplace_back([&, i] {
        read_until<drivers::CanFrame>(*buses[i].bus, stopping, summary.buses[i].faults, [&](drivers::CanFrame& frame) {
          if (frame.error) return;
          std::lock_guard lock(writer_mutex);
          // Buses are read by separate threads: a frame may reach the lock after a later one of
          // another bus, and can.log is one time-ordered file.
          frame.t_ns = std::max(frame.t_ns, last_can_t);
          if (auto s = writer->add_can_frame(frame, buses[i].interface); !s) {
            if (write_error.empty()) write_error = s.message();
            return;
          }
          last_can_t = frame.t_ns;
          ++summary.buses[i].frames;
          if (decoder) decoder->add(frame, buses[i].interface);
        });
      });
    }
    if (hooks.on_started) hooks.on_started();

    // The supervisor: this thread decides when to stop.
    TimeNs next_disk_check = start + kDiskCheckNs;
    while (summary.stop_reason.empty()) {
      platform::sleep_until_ns(platform::now_ns() + 50 * platform::kNsPerMs);
      const TimeNs now = platform::now_ns();
      {
        std::lock_guard lock(writer_mutex);
        if (!write_error.empty()) summary.stop_reason = "write failed: " + write_error;
      }
      if (!summary.stop_reason.empty()) break;
      if (stop.load()) {
        summary.stop_reason = "stop requested";
      } else if (options.duration_s > 0 && platform::ns_to_seconds(now - start) >= options.duration_s) {
        summary.stop_reason = "duration reached";
      } else if (!cameras.empty() && cameras_running.load() == 0) {
        summary.stop_reason = "every camera ended";
      } else if (now >= next_disk_check) {
        next_disk_check = now + kDiskCheckNs;
        if (const auto available = free_bytes(options.out); available < min_free) {
          summary.stop_reason = fmt::format("free disk space {:.0f} MB below --min-free-mb {}",
                                            static_cast<double>(available) / (1024.0 * 1024.0), options.min_free_mb);
        }
      }
    }
    stopping.store(true);
    for (auto& reader : readers) reader.join();
    for (auto& queue : queues) queue->close();
  }  // writers drain their queues and join here
  for (std::size_t i = 0; i < queues.size(); ++i) summary.cameras[i].dropped += queues[i]->dropped();
  summary.duration_s = platform::ns_to_seconds(platform::now_ns() - start);
  if (decoder) summary.distance_m = decoder->total_distance_m();
  if (auto s = writer->finish(); !s) {
    return platform::make_error("{} (stopped: {}; the recording is not valid)", s.message(), summary.stop_reason);
  }
  log->info("stopped: {}", summary.stop_reason);
  return summary;
}

std::string format_summary(const RecordSummary& s, const std::string& out) {
  std::string text = fmt::format("recording: {}\nstopped: {}\nduration: {:.1f} s\n", out, s.stop_reason, s.duration_s);
  for (const auto& c : s.cameras) {
    text += fmt::format("camera {}: {} frames, {} dropped, {} faults\n", c.name, c.frames, c.dropped, c.faults);
  }
  for (const auto& b : s.buses) text += fmt::format("CAN {}: {} frames, {} faults\n", b.interface, b.frames, b.faults);
  if (s.odometry) {
    text += fmt::format("travelled distance: {:.3f} m\n", s.distance_m);
  } else {
    text += "travelled distance: n/a (no [odometry] signals in the config)\n";
  }
  return text;
}

}  // namespace retrace::tools
