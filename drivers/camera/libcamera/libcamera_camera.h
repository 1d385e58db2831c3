// LibcameraCamera: CSI cameras on embedded boards (Raspberry Pi, Rockchip, i.MX) through libcamera's
// C++ API (CameraManager, one Viewfinder stream, a FrameBufferAllocator ring of requests).
//
// Open: the camera by id (`cam --list` prints them; empty = the first), the stream configured to
// pixel format YUYV, R8 (grey) or RGB888 and the size, which validate() must not adjust (an adjusted
// configuration is an error naming what the camera offered); frame duration limits from fps,
// exposure (ExposureTime, us) and gain (AnalogueGain) as start controls.
//
// read(): waits for a completed request, converts its mmap-ed dmabuf plane into a pool buffer and
// queues the request again. FrameMetadata::timestamp (the sensor's start of exposure, CLOCK_MONOTONIC
// in libcamera) becomes Frame::t_sensor_ns. A frame whose metadata is not FrameSuccess is corrupt:
// counted and skipped. The camera's disconnected signal, or no frame for stall_timeout, closes it;
// later read()s reopen it with backoff.
//
// Tested here only to the point where the camera manager starts and enumerates (this machine has no
// camera libcamera supports); the streaming path is written against the API and untested.
//
// Thread-safety: read() from one thread; completed requests arrive on libcamera's thread and are
// handed over under a mutex.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "drivers/camera/camera.h"
#include "drivers/camera/convert.h"
#include "drivers/camera/live_options.h"
#include "drivers/device/reconnect.h"
#include "platform/buffer_pool.h"
#include "platform/config.h"
#include "platform/result.h"

namespace libcamera {
class Camera;
class CameraManager;
class FrameBuffer;
class FrameBufferAllocator;
class Request;
class Stream;
}  // namespace libcamera

namespace retrace::drivers::libcam {

struct LibcameraOptions {
  std::string camera;                 // libcamera id; empty: the first camera
  std::string pixel_format = "YUYV";  // YUYV, R8 or RGB888
  int width = 640;
  int height = 480;
  std::optional<double> fps;
  std::optional<int> exposure_us;
  std::optional<double> gain;
  int buffers = 4;
  camera::LiveOptions live;
};

// Reads a [cameras.*] table of kind libcamera: camera, pixel_format, width, height, fps,
// exposure_us, gain, buffers, output, pool_buffers, stall_timeout_ms, reconnect_initial_ms,
// reconnect_max_ms.
platform::Status load_options(const platform::ConfigTable& table, LibcameraOptions& options);

// Starts a camera manager and returns the ids of the cameras it finds.
platform::Result<std::vector<std::string>> list_cameras();

struct LibcameraCounters {
  std::uint64_t frames = 0;
  std::uint64_t corrupt = 0;
  std::uint64_t dropped = 0;
  std::uint64_t disconnects = 0;
  std::uint64_t reconnects = 0;
};

class LibcameraCamera final : public Camera {
 public:
  static platform::Result<std::unique_ptr<LibcameraCamera>> open(const LibcameraOptions& options);
  ~LibcameraCamera() override;

  std::string name() const override { return "libcamera:" + id_; }
  int width() const override { return options_.width; }
  int height() const override { return options_.height; }
  PixelFormat format() const override { return options_.live.output; }
  ReadResult read(Frame& frame, platform::TimeNs timeout_ns) override;

  const LibcameraCounters& counters() const { return counters_; }

 private:
  explicit LibcameraCamera(const LibcameraOptions& options);
  platform::Status start();
  void stop();
  ReadResult lose(std::string message);
  void on_request_completed(libcamera::Request* request);
  void on_disconnected();

  struct Plane {
    void* address = nullptr;
    std::size_t length = 0;
  };

  LibcameraOptions options_;
  std::string id_;
  camera::SourceFormat source_format_ = camera::SourceFormat::kYuyv;
  std::size_t stride_ = 0;
  std::unique_ptr<libcamera::CameraManager> manager_;
  std::shared_ptr<libcamera::Camera> camera_;
  std::unique_ptr<libcamera::FrameBufferAllocator> allocator_;
  libcamera::Stream* stream_ = nullptr;
  std::vector<std::unique_ptr<libcamera::Request>> requests_;
  std::map<const libcamera::FrameBuffer*, Plane> planes_;
  std::mutex mutex_;
  std::condition_variable completed_cv_;
  std::deque<libcamera::Request*> completed_;  // guarded by mutex_
  std::atomic<bool> disconnected_{false};
  camera::FrameConverter converter_;
  platform::BufferPool pool_;
  device::Backoff backoff_;
  bool ever_started_ = false;
  platform::TimeNs last_frame_ns_ = 0;
  std::uint64_t next_sequence_ = 0;
  LibcameraCounters counters_;
};

}  // namespace retrace::drivers::libcam
