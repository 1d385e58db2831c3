// Options every live camera driver shares (V4L2, Aravis, libcamera): the pipeline's pixel format,
// the frame pool, when a silent camera counts as hung, and the reconnect backoff.
#pragma once

#include <cstddef>
#include <optional>
#include <string_view>

#include "drivers/camera/camera.h"
#include "drivers/device/reconnect.h"
#include "platform/buffer_pool.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::camera {

struct LiveOptions {
  PixelFormat output = PixelFormat::kBgr8;
  std::size_t pool_buffers = 4;  // frames the consumer may hold at once
  // No frame for this long while streaming: the camera is taken as hung and reopened.
  platform::TimeNs stall_timeout_ns = 2 * platform::kNsPerSecond;
  device::BackoffOptions reconnect;
  int camera_index = 0;  // Frame::camera
};

// Reads output ("bgr8" or "gray8"), pool_buffers, stall_timeout_ms and the reconnect keys
// (reconnect_initial_ms, reconnect_max_ms), which each driver lists in its reject_unknown().
platform::Status load_live_options(const platform::ConfigTable& table, LiveOptions& options);

// Fills `frame` with a delivered image of a live camera; `pixels` moves into it.
void deliver(Frame& frame, std::uint64_t sequence, const LiveOptions& live, int width, int height,
             platform::TimeNs t_capture_ns, platform::TimeNs t_sensor_ns, platform::PooledBuffer pixels);

// Reads an optional key into `out`, which stays unset when the key is absent.
template <typename T>
platform::Status get_optional(const platform::ConfigTable& table, std::string_view key,
                              std::optional<T>& out) {
  if (!table.contains(key)) return {};
  T value{};
  if (auto s = table.get(key, value); !s) return s;
  out = value;
  return {};
}

}  // namespace retrace::drivers::camera
