// The devices of a vehicle config: `[cameras.<name>]` and `[can.<name>]` sections, each with a
// `kind` and that driver's own keys (docs/hardware.md), read into options and then opened behind the
// Camera and CanBus interfaces. `retrace record` and `retrace run` go through here, so a config that
// records is a config that runs.
//
//   [cameras.left]           kind = "v4l2" | "aravis" | "libcamera" | "replay"
//   [can.can0]               kind = "socketcan" | "slcan" | "candump"
//
// The kinds are the entries of drivers/device/device_kinds.h's tables; nothing here names a driver.
// Sections keep the order of the file: the first camera is index 0 (`pipeline.camera`). A CAN
// section's name is the interface name odometry signals and can.log refer to ("can0").
//
// Replay kinds ("replay" cameras, "candump" buses) play files on the live clock: every one of them in
// a config shares one ReplayClock at recorded pace, and their timestamps are moved onto
// platform::now_ns()'s clock, so a logged CAN stream lines up with a live camera (the Aravis fake
// camera demo) and frames and CAN of one recording interleave as they were recorded
// (drivers/replay/live_replay.h).
//
// Ownership: Devices owns the devices, the recordings and logs they play, and the clock.
// Thread-safety: as each device documents (one reader thread per device).
#pragma once

#include <any>
#include <memory>
#include <string>
#include <vector>

#include "drivers/camera/camera.h"
#include "drivers/can/can_bus.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::device {

// A section's kind and its options: the kind's own options type (v4l2::V4l2Options,
// aravis::AravisOptions, replay::ReplayCameraConfig, socketcan::SocketCanOptions, ...), which a
// caller that includes that driver's header may read or change with options_as<T>() before opening.
struct DeviceSection {
  std::string name;  // the section name: [cameras.<name>], [can.<name>] (the interface name)
  std::string kind;
  std::string where;  // "file:line" of the section, for messages
  std::any options;

  template <typename T>
  T* options_as() {
    return std::any_cast<T>(&options);
  }
  template <typename T>
  const T* options_as() const {
    return std::any_cast<T>(&options);
  }
};
using CameraConfig = DeviceSection;
using BusConfig = DeviceSection;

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
  friend platform::Result<std::unique_ptr<Devices>> open_devices(const DeviceConfig&);
  struct Replay;
  std::unique_ptr<Replay> replay_;  // recordings, logs and the clock of the replay kinds
  std::vector<OpenCamera> cameras_;
  std::vector<OpenBus> buses_;
};

// Opens every configured device, in order; the first that fails ends it with its message.
platform::Result<std::unique_ptr<Devices>> open_devices(const DeviceConfig& config);

}  // namespace retrace::drivers::device
