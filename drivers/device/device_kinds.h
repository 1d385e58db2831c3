// The device kinds of a vehicle config: one table of camera kinds and one of CAN kinds, each entry
// the `kind` string of a [cameras.<name>] or [can.<name>] section, how its driver reads its keys and
// how it opens. open_devices.h goes through these tables only, so a new camera or CAN backend is its
// own folder under drivers/ plus one entry in device_kinds.cpp (docs/architecture.md).
//
// Options travel as std::any holding the kind's own options type (v4l2::V4l2Options, ...), so no
// caller of open_devices.h sees a driver's header; a caller that needs one includes it itself.
#pragma once

#include <any>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "drivers/camera/camera.h"
#include "drivers/can/can_bus.h"
#include "platform/clock.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers {
class ReplayClock;
}  // namespace retrace::drivers

namespace retrace::drivers::device {

// What reading a section needs besides its table.
struct LoadContext {
  std::string name;      // the section's name: [cameras.<name>], [can.<name>] (the interface name)
  int index = 0;         // cameras: the index in file order (Frame::camera, pipeline.camera)
  std::string base_dir;  // relative paths are resolved against it
};

// A kind that plays a file (recording, log) reads it before any device opens, so every such device
// of a config shares one replay clock, whose origin is the earliest first_ns of them all.
struct Prepared {
  std::shared_ptr<void> state;               // what open() plays; lives as long as the devices
  std::optional<platform::TimeNs> first_ns;  // the earliest time it plays
};

struct OpenContext {
  int index = 0;                 // cameras: as LoadContext::index
  Prepared* prepared = nullptr;  // what prepare() returned (kinds with a prepare)
  ReplayClock* clock = nullptr;  // the shared replay clock (kinds with a prepare)
};

template <typename Device>
struct DeviceKind {
  std::string_view kind;
  // False for a kind this build leaves out ("aravis" without Aravis): named as such in errors.
  bool compiled_in = true;
  // The section's driver keys into the kind's options type.
  platform::Result<std::any> (*load)(const platform::ConfigTable& table,
                                     const LoadContext& context) = nullptr;
  // Optional (replay kinds): reads the files the device plays.
  platform::Result<Prepared> (*prepare)(const std::any& options) = nullptr;
  platform::Result<std::unique_ptr<Device>> (*open)(const std::any& options,
                                                    const OpenContext& context) = nullptr;
};
using CameraKind = DeviceKind<Camera>;
using CanKind = DeviceKind<CanBus>;

// Every kind this source knows, compiled in or not, in the order messages list them.
std::span<const CameraKind> camera_kind_table();
std::span<const CanKind> can_kind_table();

}  // namespace retrace::drivers::device
