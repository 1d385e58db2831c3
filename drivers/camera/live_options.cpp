// Options shared by the live camera drivers.
#include "drivers/camera/live_options.h"

#include <string>
#include <utility>

namespace retrace::drivers::camera {

platform::Status load_live_options(const platform::ConfigTable& table, LiveOptions& options) {
  std::string output = options.output == PixelFormat::kGray8 ? "gray8" : "bgr8";
  std::int64_t pool = static_cast<std::int64_t>(options.pool_buffers);
  double stall_ms = platform::ns_to_ms(options.stall_timeout_ns);
  if (auto s = table.get("output", output); !s) return s;
  if (auto s = table.get("pool_buffers", pool); !s) return s;
  if (auto s = table.get("stall_timeout_ms", stall_ms); !s) return s;
  if (auto s = device::load_backoff(table, options.reconnect); !s) return s;
  if (output != "bgr8" && output != "gray8") {
    return platform::make_error("{}: key '{}': expected \"bgr8\" or \"gray8\", got \"{}\"",
                                table.where("output"), table.path("output"), output);
  }
  if (pool < 1 || pool > 64) {
    return platform::make_error("{}: key '{}': expected 1..64 buffers", table.where("pool_buffers"),
                                table.path("pool_buffers"));
  }
  if (stall_ms <= 0) {
    return platform::make_error("{}: key '{}': expected a positive time in milliseconds",
                                table.where("stall_timeout_ms"), table.path("stall_timeout_ms"));
  }
  options.output = output == "gray8" ? PixelFormat::kGray8 : PixelFormat::kBgr8;
  options.pool_buffers = static_cast<std::size_t>(pool);
  options.stall_timeout_ns = static_cast<platform::TimeNs>(stall_ms * 1e6);
  return {};
}

void deliver(Frame& frame, std::uint64_t sequence, const LiveOptions& live, int width, int height,
             platform::TimeNs t_capture_ns, platform::TimeNs t_sensor_ns, platform::PooledBuffer pixels) {
  frame.sequence = sequence;
  frame.camera = live.camera_index;
  frame.t_capture_ns = t_capture_ns;
  frame.t_sensor_ns = t_sensor_ns;
  frame.width = width;
  frame.height = height;
  frame.format = live.output;
  frame.buffer = std::move(pixels);
}

}  // namespace retrace::drivers::camera
