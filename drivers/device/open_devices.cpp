// Reads the [cameras] and [can] sections of a vehicle config and opens the devices they name.
#include "drivers/device/open_devices.h"

#include <algorithm>
#include <filesystem>

#include <fmt/format.h>

#include "drivers/camera/replay/replay_camera.h"
#include "drivers/can/candump/candump.h"
#include "drivers/can/candump/candump_bus.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_clock.h"
#include "platform/log.h"
#include "platform/text.h"

namespace retrace::drivers::device {
namespace {

using platform::ConfigTable;
using platform::make_error;
using platform::Status;
using platform::TimeNs;

std::string join(const std::vector<std::string>& items) {
  std::string out;
  for (const auto& item : items) out += (out.empty() ? "" : ", ") + item;
  return out;
}

std::string resolve(const std::string& base_dir, const std::string& path) {
  if (path.empty() || std::filesystem::path(path).is_absolute()) return path;
  return (std::filesystem::path(base_dir) / path).lexically_normal().string();
}

// The `kind` of a section, required and one of `kinds`.
platform::Result<std::string> kind_of(const ConfigTable& table, const std::vector<std::string>& kinds,
                                      std::string_view what) {
  std::string kind;
  if (auto s = table.require("kind", kind); !s) return s.error();
  if (std::find(kinds.begin(), kinds.end(), kind) != kinds.end()) return kind;
  const bool known = kind == "aravis" || kind == "libcamera";
  return make_error("{}: key '{}': {} kind \"{}\" is {}; kinds compiled in: {}", table.where("kind"),
                    table.path("kind"), what, kind, known ? "not compiled into this build" : "unknown",
                    join(kinds));
}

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
    return make_error("{}: key '{}': expected 1..64 buffers", t.where("pool_buffers"), t.path("pool_buffers"));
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

platform::Result<CameraConfig> load_camera(const ConfigTable& t, const std::string& name, int index,
                                           const std::string& base_dir) {
  auto kind = kind_of(t, camera_kinds(), "camera");
  if (!kind) return kind.error();
  CameraConfig c{name, *kind, t.where(), {}};
  Status status;
  // A live camera's options: its index, then its driver's keys.
  auto live = [&](auto options, auto&& load) {
    options.live.camera_index = index;
    status = load(t, options);
    c.options = std::move(options);
  };
  if (*kind == "v4l2") {
    live(v4l2::V4l2Options{}, [](const ConfigTable& table, auto& o) { return v4l2::load_options(table, o); });
#ifdef RETRACE_ARAVIS_ENABLED
  } else if (*kind == "aravis") {
    live(aravis::AravisOptions{}, [](const ConfigTable& table, auto& o) { return aravis::load_options(table, o); });
#endif
#ifdef RETRACE_LIBCAMERA_ENABLED
  } else if (*kind == "libcamera") {
    live(libcam::LibcameraOptions{}, [](const ConfigTable& table, auto& o) { return libcam::load_options(table, o); });
#endif
  } else {  // "replay": kind_of() let only compiled-in kinds through
    ReplayCameraConfig o;
    status = load_replay_camera(t, base_dir, o);
    c.options = std::move(o);
  }
  if (!status) return status.error();
  return c;
}

platform::Result<BusConfig> load_bus(const ConfigTable& t, const std::string& name, const std::string& base_dir) {
  auto kind = kind_of(t, can_kinds(), "CAN");
  if (!kind) return kind.error();
  BusConfig b{name, *kind, t.where(), {}};
  Status status;
  if (*kind == "socketcan") {
    socketcan::SocketCanOptions o;
    o.interface = name;  // [can.can0] is interface can0 unless it says otherwise
    status = socketcan::load_options(t, o);
    b.options = std::move(o);
  } else if (*kind == "slcan") {
    slcan::SlcanOptions o;
    status = slcan::load_options(t, o);
    b.options = std::move(o);
  } else {
    CandumpBusConfig o;
    o.interface = name;
    status = load_candump_bus(t, base_dir, o);
    b.options = std::move(o);
  }
  if (!status) return status.error();
  return b;
}

// --- Replay kinds on the live clock ----------------------------------------------------------------

// A recorded camera whose sensor timestamps are moved onto the live clock.
class LiveReplayCamera final : public Camera {
 public:
  LiveReplayCamera(std::unique_ptr<replay::ReplayCamera> inner, ReplayClock& clock, int index)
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
  std::unique_ptr<replay::ReplayCamera> inner_;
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

// Moves an opened device into `out`, or returns why it did not open.
template <typename Base, typename Opened>
Status take(platform::Result<std::unique_ptr<Opened>> opened, std::unique_ptr<Base>& out) {
  if (!opened) return make_error("{}", opened.message());
  out = std::move(*opened);
  return {};
}

}  // namespace

std::vector<std::string> camera_kinds() {
  std::vector<std::string> kinds = {"v4l2"};
#ifdef RETRACE_ARAVIS_ENABLED
  kinds.push_back("aravis");
#endif
#ifdef RETRACE_LIBCAMERA_ENABLED
  kinds.push_back("libcamera");
#endif
  kinds.push_back("replay");
  return kinds;
}

std::vector<std::string> can_kinds() { return {"socketcan", "slcan", "candump"}; }

platform::Result<DeviceConfig> load_device_config(const ConfigTable& root, const std::string& base_dir) {
  DeviceConfig config;
  auto cameras = root.table("cameras");
  if (!cameras) return cameras.error();
  int index = 0;
  for (const auto& name : cameras->keys()) {
    auto table = cameras->table(name);
    if (!table) return table.error();
    auto camera = load_camera(*table, name, index++, base_dir);
    if (!camera) return camera.error();
    config.cameras.push_back(std::move(*camera));
  }
  auto buses = root.table("can");
  if (!buses) return buses.error();
  for (const auto& name : buses->keys()) {
    auto table = buses->table(name);
    if (!table) return table.error();
    auto bus = load_bus(*table, name, base_dir);
    if (!bus) return bus.error();
    config.buses.push_back(std::move(*bus));
  }
  return config;
}

struct Devices::Replay {
  std::vector<std::unique_ptr<recording::Recording>> recordings;
  std::unique_ptr<ReplayClock> clock;
};

Devices::Devices() : replay_(std::make_unique<Replay>()) {}
Devices::~Devices() {
  // Devices borrow the clock and the recordings: they go first.
  cameras_.clear();
  buses_.clear();
}

void Devices::start() {
  if (replay_->clock) replay_->clock->start();
}

platform::Result<std::unique_ptr<Devices>> open_devices(const DeviceConfig& config, const OpenHooks& hooks) {
  auto devices = std::make_unique<Devices>();
  auto& replay = *devices->replay_;

  // The replay kinds' files first: their earliest time is the shared clock's origin.
  std::vector<std::vector<CanFrame>> logs(config.buses.size());
  bool any_replay = false;
  TimeNs origin = 0;
  auto consider = [&](TimeNs t) {
    origin = any_replay ? std::min(origin, t) : t;
    any_replay = true;
  };
  std::vector<int> recording_camera(config.cameras.size(), -1);
  for (std::size_t i = 0; i < config.cameras.size(); ++i) {
    const auto* o = std::get_if<ReplayCameraConfig>(&config.cameras[i].options);
    if (o == nullptr) continue;
    auto recording = recording::Recording::open(o->recording);
    if (!recording) return make_error("camera '{}' ({}): {}", config.cameras[i].name, config.cameras[i].where,
                                      recording.message());
    const int camera = o->camera.empty() ? 0 : recording->camera_index(o->camera);
    if (camera < 0 || recording->info().cameras.empty()) {
      return make_error("camera '{}' ({}): recording {} has no camera '{}'", config.cameras[i].name,
                        config.cameras[i].where, o->recording, o->camera);
    }
    for (const auto& entry : recording->frames()) {
      if (entry.camera == camera) {
        consider(entry.t_ns);
        break;
      }
    }
    recording_camera[i] = camera;
    replay.recordings.push_back(std::make_unique<recording::Recording>(std::move(*recording)));
  }
  for (std::size_t i = 0; i < config.buses.size(); ++i) {
    const auto* o = std::get_if<CandumpBusConfig>(&config.buses[i].options);
    if (o == nullptr) continue;
    const auto text = platform::read_file(o->file);
    if (!text) return make_error("CAN '{}' ({}): {}: cannot read the file", config.buses[i].name,
                                 config.buses[i].where, o->file);
    auto records = candump::parse_log(*text, o->file);
    if (!records) return make_error("CAN '{}' ({}): {}", config.buses[i].name, config.buses[i].where,
                                    records.message());
    for (const auto& record : *records) {
      if (o->interface.empty() || record.interface == o->interface) logs[i].push_back(record.frame);
    }
    if (logs[i].empty()) {
      return make_error("CAN '{}' ({}): {} has no frames of interface '{}'", config.buses[i].name,
                        config.buses[i].where, o->file, o->interface);
    }
    consider(logs[i].front().t_ns);
  }
  if (any_replay) replay.clock = std::make_unique<ReplayClock>(ReplayClock::Mode::kRecordedPace, origin);

  auto log = platform::logger("devices");
  std::size_t next_recording = 0;
  for (std::size_t i = 0; i < config.cameras.size(); ++i) {
    const auto& c = config.cameras[i];
    std::unique_ptr<Camera> camera;
    Status status;
    if (const auto* v4l2_options = std::get_if<v4l2::V4l2Options>(&c.options)) {
      status = take(v4l2::V4l2Camera::open(*v4l2_options, v4l2::system_kernel()), camera);
    } else if (const auto* aravis_options = std::get_if<aravis::AravisOptions>(&c.options)) {
#ifdef RETRACE_ARAVIS_ENABLED
      aravis::AravisOptions options = *aravis_options;
      // Aravis' fake camera ("Fake_1") lives on an interface Aravis hides unless asked for.
      if (options.camera.rfind("Fake_", 0) == 0) aravis::enable_fake_interface();
      if (hooks.aravis_on_open) options.on_open = hooks.aravis_on_open;
      status = take(aravis::AravisCamera::open(options), camera);
#else
      (void)aravis_options;
      status = make_error("not compiled in");
#endif
    } else if (const auto* libcamera_options = std::get_if<libcam::LibcameraOptions>(&c.options)) {
#ifdef RETRACE_LIBCAMERA_ENABLED
      status = take(libcam::LibcameraCamera::open(*libcamera_options), camera);
#else
      (void)libcamera_options;
      status = make_error("not compiled in");
#endif
    } else {
      const auto& o = std::get<ReplayCameraConfig>(c.options);
      replay::ReplayCameraOptions options;
      options.format = o.output;
      options.pool_buffers = static_cast<std::size_t>(o.pool_buffers);
      auto inner = std::make_unique<replay::ReplayCamera>(*replay.recordings[next_recording++],
                                                          recording_camera[i], *replay.clock, options);
      camera = std::make_unique<LiveReplayCamera>(std::move(inner), *replay.clock, static_cast<int>(i));
    }
    if (!status) return make_error("camera '{}' ({}, kind {}): {}", c.name, c.where, c.kind, status.message());
    log->info("camera {} '{}': {} ({}x{})", i, c.name, camera->name(), camera->width(), camera->height());
    devices->cameras_.push_back({c.name, c.kind, std::move(camera)});
  }
  for (std::size_t i = 0; i < config.buses.size(); ++i) {
    const auto& b = config.buses[i];
    std::unique_ptr<CanBus> bus;
    Status status;
    if (const auto* socketcan_options = std::get_if<socketcan::SocketCanOptions>(&b.options)) {
      status = take(socketcan::SocketCanBus::open(*socketcan_options, socketcan::kernel_sockets()), bus);
    } else if (const auto* slcan_options = std::get_if<slcan::SlcanOptions>(&b.options)) {
      status = take(slcan::SlcanBus::open(*slcan_options), bus);
    } else {
      const auto& o = std::get<CandumpBusConfig>(b.options);
      const std::string name = o.interface.empty() ? fmt::format("candump:{}", o.file)
                                                   : fmt::format("candump:{}#{}", o.file, o.interface);
      bus = std::make_unique<LiveLogBus>(name, std::move(logs[i]), o.loop, *replay.clock);
    }
    if (!status) return make_error("CAN '{}' ({}, kind {}): {}", b.name, b.where, b.kind, status.message());
    log->info("CAN '{}': {}", b.name, bus->name());
    devices->buses_.push_back({b.name, b.kind, std::move(bus)});
  }
  (void)hooks;
  return devices;
}

}  // namespace retrace::drivers::device
