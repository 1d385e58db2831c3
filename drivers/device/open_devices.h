// The devices of a vehicle config: `[cameras.<name>]` and `[can.<name>]` sections, each with a
// `kind` and that driver's own keys (docs/hardware.md), read into options and then opened behind the
// Camera and CanBus interfaces. `retrace record` and `retrace run` go through here, so a config that
// records is a config that runs.
//
//   [cameras.left]           kind = "v4l2" | "aravis" | "libcamera" | "replay"
//   [can.can0]               kind = "socketcan" | "slcan" | "candump"
//
// Sections keep the order of the file: the first camera is index 0 (`pipeline.camera`). A CAN
// section's name is the interface name odometry signals and can.log refer to ("can0").
//
// Replay kinds ("replay" cameras, "candump" buses) play files on the live clock: every one of them in
// a config shares one ReplayClock at recorded pace, and their timestamps are moved onto
// platform::now_ns()'s clock, so a logged CAN stream lines up with a live camera (the Aravis fake
// camera demo) and frames and CAN of one recording interleave as they were recorded.
//
// Ownership: Devices owns the devices, the recordings and logs they play, and the clock.
// Thread-safety: as each device documents (one reader thread per device).
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <variant>
#include <vector>

#include "drivers/camera/aravis/aravis_camera.h"
#include "drivers/camera/camera.h"
#include "drivers/camera/libcamera/libcamera_camera.h"
#include "drivers/camera/v4l2/v4l2_camera.h"
#include "drivers/can/can_bus.h"
#include "drivers/can/slcan/slcan_bus.h"
#include "drivers/can/socketcan/socketcan_bus.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::device {

// A camera of a recording played as a device: `recording` (folder, relative to the config file),
// `camera` (its name in recording.yaml; default the first), output, pool_buffers.
struct ReplayCameraConfig {
  std::string recording;
  std::string camera;
  PixelFormat output = PixelFormat::kBgr8;
  int pool_buffers = 4;
};

// A can-utils `candump -l` log played as a bus: `file` (relative to the config file), `interface`
// (the log's interface to take; default the section's name; "" takes every line), `loop` (start
// again after the last frame, times continuing, for demos that run for as long as one likes).
struct CandumpBusConfig {
  std::string file;
  std::string interface;
  bool loop = false;
};

struct CameraConfig {
  std::string name;   // the section name: [cameras.<name>]
  std::string kind;
  std::string where;  // "file:line" of the section, for messages
  std::variant<v4l2::V4l2Options, aravis::AravisOptions, libcam::LibcameraOptions, ReplayCameraConfig> options;
};

struct BusConfig {
  std::string name;  // the section name: [can.<name>], the interface name of odometry signals
  std::string kind;
  std::string where;
  std::variant<socketcan::SocketCanOptions, slcan::SlcanOptions, CandumpBusConfig> options;
};

struct DeviceConfig {
  std::vector<CameraConfig> cameras;
  std::vector<BusConfig> buses;
};

// Kinds compiled into this build ("aravis" needs Aravis, "libcamera" libcamera).
std::vector<std::string> camera_kinds();
std::vector<std::string> can_kinds();

// Reads the [cameras] and [can] tables of a config's root (other tables are left alone). Errors
// name file, line and key; an unknown or not compiled-in kind lists the kinds compiled in. Relative
// paths are resolved against base_dir.
platform::Result<DeviceConfig> load_device_config(const platform::ConfigTable& root, const std::string& base_dir);

struct OpenHooks {
  // Called with every Aravis camera after each (re)open, before it streams (tests fill Aravis' fake
  // camera with recorded frames).
  std::function<void(ArvCamera*)> aravis_on_open;
};

struct OpenCamera {
  std::string name;
  std::string kind;
  std::unique_ptr<Camera> camera;
};

struct OpenBus {
  std::string interface;  // the section name
  std::string kind;
  std::unique_ptr<CanBus> bus;
};

class Devices {
 public:
  Devices();
  ~Devices();
  Devices(const Devices&) = delete;
  Devices& operator=(const Devices&) = delete;

  std::vector<OpenCamera>& cameras() { return cameras_; }
  std::vector<OpenBus>& buses() { return buses_; }
  // Anchors the replay devices' clock to now (else their first read does).
  void start();

 private:
  friend platform::Result<std::unique_ptr<Devices>> open_devices(const DeviceConfig&, const OpenHooks&);
  struct Replay;
  std::unique_ptr<Replay> replay_;  // recordings, logs and the clock of the replay kinds
  std::vector<OpenCamera> cameras_;
  std::vector<OpenBus> buses_;
};

// Opens every configured device, in order; the first that fails ends it with its message.
platform::Result<std::unique_ptr<Devices>> open_devices(const DeviceConfig& config, const OpenHooks& hooks = {});

}  // namespace retrace::drivers::device
