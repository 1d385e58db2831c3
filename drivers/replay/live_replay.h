// The replay kinds of a vehicle config: a camera of a recording (`kind = "replay"`) and a can-utils
// `candump -l` log (`kind = "candump"`) played as devices on the live clock. Their files are read
// before any device opens (prepare_*), so every such device of a config shares one ReplayClock at
// recorded pace whose origin is the earliest item played; the devices then move their timestamps
// onto platform::now_ns()'s clock, so a logged CAN stream lines up with a live camera and frames and
// CAN of one recording interleave as they were recorded.
//
// The cameras and buses are ReplayCamera and CandumpBus, the devices ReplayDevices (`retrace
// replay`) builds. A config does not use ReplayDevices itself, which would change what it plays:
// ReplayDevices owns one clock per recording, its origin the recording's first frame or CAN frame,
// where a config's replay cameras and candump logs share one clock; it builds every camera and bus of
// a recording where a section plays one camera; at recorded pace it drops a frame that finds no free
// buffer, where a config's replay camera waits for one; and it keeps the recording's timestamps and
// camera numbers, where a config's devices take the live clock and the config's camera order.
//
// Ownership: a prepared recording must outlive the camera opened on it; the clock must outlive both.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "drivers/camera/camera.h"
#include "drivers/can/can_bus.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_clock.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::replay {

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

// Reads a [cameras.*] table of kind replay; relative paths against base_dir.
platform::Status load_replay_camera(const platform::ConfigTable& table, const std::string& base_dir,
                                    ReplayCameraConfig& options);
// Reads a [can.*] table of kind candump (`interface` preset to the section's name by the caller).
platform::Status load_candump_bus(const platform::ConfigTable& table, const std::string& base_dir,
                                  CandumpBusConfig& options);

// A replay camera's recording, opened, and the camera of it to play.
struct PreparedRecording {
  std::unique_ptr<recording::Recording> recording;
  int camera = 0;
  std::optional<platform::TimeNs> first_ns;  // its first frame, if any
};
platform::Result<PreparedRecording> prepare_replay_camera(const ReplayCameraConfig& options);

// A candump bus's log, read and filtered to its interface (never empty).
struct PreparedLog {
  std::vector<CanFrame> frames;
};
platform::Result<PreparedLog> prepare_candump_bus(const CandumpBusConfig& options);

// The camera of `prepared` on `clock`, its frames stamped on the live clock and numbered `index`
// (Frame::camera).
std::unique_ptr<Camera> open_replay_camera(const ReplayCameraConfig& options,
                                           const PreparedRecording& prepared, ReplayClock& clock, int index);
// The log of `prepared` (moved out of it) on `clock`, stamped on the live clock; with `loop`, played
// again and again, each pass continuing where the last one's time ended.
std::unique_ptr<CanBus> open_candump_bus(const CandumpBusConfig& options, PreparedLog& prepared,
                                         ReplayClock& clock);

}  // namespace retrace::drivers::replay
