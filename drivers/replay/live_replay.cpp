// The replay kinds of a vehicle config: recorded cameras and candump logs on the live clock.
#include "drivers/replay/live_replay.h"

#include <filesystem>

#include <fmt/format.h>

#include "drivers/camera/replay/replay_camera.h"
#include "drivers/can/candump/candump.h"
#include "drivers/can/candump/candump_bus.h"
#include "platform/text.h"

namespace retrace::drivers::replay {
namespace {

using platform::ConfigTable;
using platform::make_error;
using platform::Status;
using platform::TimeNs;

std::string resolve(const std::string& base_dir, const std::string& path) {
  if (path.empty() || std::filesystem::path(path).is_absolute()) return path;
  return (std::filesystem::path(base_dir) / path).lexically_normal().string();
}

// A recorded camera whose sensor timestamps are moved onto the live clock.
class LiveReplayCamera final : public Camera {
 public:
  LiveReplayCamera(std::unique_ptr<ReplayCamera> inner, ReplayClock& clock, int index)
      : inner_(std::move(inner)), clock_(clock), index_(index) {}
  std::string name() const override { return inner_->name(); }
  int width() const override { return inner_->width(); }
  int height() const override { return inner_->height(); }
  PixelFormat format() const override { return inner_->format(); }
  ReadResult read(Frame& frame, TimeNs timeout_ns) override {
    auto result = inner_->read(frame, timeout_ns);
    if (result.status == ReadStatus::kOk) {
      frame.t_sensor_ns = clock_.due_ns(frame.t_sensor_ns);
      frame.camera = index_;
    }
    return result;
  }

 private:
  std::unique_ptr<ReplayCamera> inner_;
  ReplayClock& clock_;
  int index_;
};

// A candump log played at its recorded pace, stamped on the live clock; with `loop`, played again
// and again (CandumpBus passes), each pass continuing where the last one's time ended.
class LiveLogBus final : public CanBus {
 public:
  LiveLogBus(const std::string& name, std::vector<CanFrame> frames, bool loop, ReplayClock& clock)
      : clock_(clock) {
    ReplayPasses passes;
    if (loop && !frames.empty()) {
      passes = {0, ReplayPasses::period_of(frames.front().t_ns, frames.back().t_ns, frames.size())};
    }
    inner_ = std::make_unique<candump::CandumpBus>(name, std::move(frames), clock, passes);
  }
  std::string name() const override { return inner_->name(); }
  ReadResult read(CanFrame& frame, TimeNs timeout_ns) override {
    auto result = inner_->read(frame, timeout_ns);
    if (result.status == ReadStatus::kOk) frame.t_ns = clock_.due_ns(frame.t_ns);
    return result;
  }

 private:
  std::unique_ptr<candump::CandumpBus> inner_;
  ReplayClock& clock_;
};

}  // namespace

Status load_replay_camera(const ConfigTable& t, const std::string& base_dir, ReplayCameraConfig& o) {
  if (auto s = t.reject_unknown({"kind", "recording", "camera", "output", "pool_buffers"}); !s) return s;
  std::string output = "bgr8";
  for (auto s : {t.require("recording", o.recording), t.get("camera", o.camera), t.get("output", output),
                 t.get("pool_buffers", o.pool_buffers)}) {
    if (!s) return s;
  }
  if (output != "bgr8" && output != "gray8") {
    return make_error("{}: key '{}': expected \"bgr8\" or \"gray8\", got \"{}\"", t.where("output"),
                      t.path("output"), output);
  }
  if (o.pool_buffers < 1 || o.pool_buffers > 64) {
    return make_error("{}: key '{}': expected 1..64 buffers", t.where("pool_buffers"),
                      t.path("pool_buffers"));
  }
  o.output = output == "gray8" ? PixelFormat::kGray8 : PixelFormat::kBgr8;
  o.recording = resolve(base_dir, o.recording);
  return {};
}

Status load_candump_bus(const ConfigTable& t, const std::string& base_dir, CandumpBusConfig& o) {
  if (auto s = t.reject_unknown({"kind", "file", "interface", "loop"}); !s) return s;
  for (auto s : {t.require("file", o.file), t.get("interface", o.interface), t.get("loop", o.loop)}) {
    if (!s) return s;
  }
  o.file = resolve(base_dir, o.file);
  return {};
}

platform::Result<PreparedRecording> prepare_replay_camera(const ReplayCameraConfig& o) {
  auto recording = recording::Recording::open(o.recording);
  if (!recording) return recording.error();
  const int camera = o.camera.empty() ? 0 : recording->camera_index(o.camera);
  if (camera < 0 || recording->info().cameras.empty()) {
    return make_error("recording {} has no camera '{}'", o.recording, o.camera);
  }
  PreparedRecording prepared;
  for (const auto& entry : recording->frames()) {
    if (entry.camera == camera) {
      prepared.first_ns = entry.t_ns;
      break;
    }
  }
  prepared.camera = camera;
  prepared.recording = std::make_unique<recording::Recording>(std::move(*recording));
  return prepared;
}

platform::Result<PreparedLog> prepare_candump_bus(const CandumpBusConfig& o) {
  const auto text = platform::read_file(o.file);
  if (!text) return make_error("{}: cannot read the file", o.file);
  auto records = candump::parse_log(*text, o.file);
  if (!records) return records.error();
  PreparedLog prepared;
  for (const auto& record : *records) {
    if (o.interface.empty() || record.interface == o.interface) prepared.frames.push_back(record.frame);
  }
  if (prepared.frames.empty()) return make_error("{} has no frames of interface '{}'", o.file, o.interface);
  return prepared;
}

std::unique_ptr<Camera> open_replay_camera(const ReplayCameraConfig& o, const PreparedRecording& prepared,
                                           ReplayClock& clock, int index) {
  ReplayCameraOptions options;
  options.format = o.output;
  options.pool_buffers = static_cast<std::size_t>(o.pool_buffers);
  auto inner = std::make_unique<ReplayCamera>(*prepared.recording, prepared.camera, clock, options);
  return std::make_unique<LiveReplayCamera>(std::move(inner), clock, index);
}

std::unique_ptr<CanBus> open_candump_bus(const CandumpBusConfig& o, PreparedLog& prepared,
                                         ReplayClock& clock) {
  const std::string name = o.interface.empty() ? fmt::format("candump:{}", o.file)
                                               : fmt::format("candump:{}#{}", o.file, o.interface);
  return std::make_unique<LiveLogBus>(name, std::move(prepared.frames), o.loop, clock);
}

}  // namespace retrace::drivers::replay
