// V4l2Camera: a USB (UVC) or CSI camera through Video4Linux2 memory-mapped streaming.
//
// Open: by path (/dev/video0) or by a name under /dev/v4l/by-id/ (stable across re-plugging and
// port changes); QUERYCAP must offer video capture with streaming; S_FMT negotiates the pixel format
// (MJPEG, YUYV or GREY) and size, and a driver that substitutes either is an error naming what it
// offered; S_PARM sets the frame rate (a driver that ignores it is logged, not fatal); exposure
// (manual, in microseconds) and gain are set with S_CTRL; REQBUFS/QUERYBUF/mmap/QBUF a ring of
// >= 4 buffers; STREAMON.
//
// read(): poll with the timeout, DQBUF, convert into a pool buffer (camera/convert.h), QBUF the
// buffer back at once so the driver never runs dry. Timestamps: the kernel's capture time of a
// buffer flagged V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC is already on the pipeline clock and becomes
// Frame::t_sensor_ns; other clocks fall back to the dequeue time. Frame::sequence follows the
// driver's own frame counter, so frames the driver dropped show as gaps.
//
// Faults (each returned as kError with a message, and counted):
//   * a buffer flagged V4L2_BUF_FLAG_ERROR, a short buffer, a JPEG that does not decode: corrupt
//     frame, skipped;
//   * DQBUF EIO (a transient driver error, e.g. lost sync): skipped;
//   * ENODEV or another error (unplugged), or no frame for stall_timeout (a hung camera): the device
//     is closed and reopened with backoff by later read() calls, which return kTimeout or kError
//     ("reconnect attempt N failed") meanwhile;
//   * every pool buffer held by the consumer: the frame is dropped.
//
// The kernel sits behind V4l2Kernel (open/ioctl/mmap/poll), so a test can play the driver's side.
//
// Thread-safety: read() from one thread (this camera's capture thread); the rest from any after.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <sys/types.h>

#include "drivers/camera/camera.h"
#include "drivers/camera/convert.h"
#include "drivers/camera/live_options.h"
#include "drivers/device/reconnect.h"
#include "platform/buffer_pool.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::v4l2 {

// The system calls of V4L2 streaming, POSIX style (-1 / MAP_FAILED and errno on failure).
class V4l2Kernel {
 public:
  virtual ~V4l2Kernel() = default;
  virtual int open(const std::string& path) = 0;  // O_RDWR | O_NONBLOCK
  virtual int close(int fd) = 0;
  virtual int ioctl(int fd, unsigned long request, void* argument) = 0;
  virtual void* mmap(std::size_t length, int fd, off_t offset) = 0;
  virtual int munmap(void* address, std::size_t length) = 0;
  // > 0: a buffer can be dequeued, 0: timeout, < 0: error.
  virtual int poll(int fd, int timeout_ms) = 0;
};

std::unique_ptr<V4l2Kernel> system_kernel();

struct V4l2Options {
  std::string device = "/dev/video0";                               // a path, or a name in /dev/v4l/by-id/
  camera::SourceFormat pixel_format = camera::SourceFormat::kYuyv;  // kYuyv, kMjpeg or kGray8
  int width = 640;
  int height = 480;
  double fps = 30;
  int buffers = 4;                 // driver ring (>= 4)
  std::optional<int> exposure_us;  // manual exposure; unset leaves the camera's auto exposure
  std::optional<int> gain;         // V4L2_CID_GAIN, device units
  camera::LiveOptions live;        // output format, pool, stall timeout, reconnect
};

// Reads a [cameras.*] table of kind v4l2: device, pixel_format ("yuyv", "mjpeg", "grey"), width,
// height, fps, buffers, exposure_us, gain, output ("bgr8", "gray8"), pool_buffers,
// stall_timeout_ms, reconnect_initial_ms, reconnect_max_ms. Errors name the file, line and key.
platform::Status load_options(const platform::ConfigTable& table, V4l2Options& options);

// "/dev/video0" stays, "usb-046d_HD_Webcam_C615-video-index0" becomes /dev/v4l/by-id/<name>.
std::string resolve_device(const std::string& device);

struct V4l2Counters {
  std::uint64_t frames = 0;
  std::uint64_t corrupt = 0;      // flagged by the driver, short, or undecodable
  std::uint64_t io_errors = 0;    // DQBUF EIO
  std::uint64_t dropped = 0;      // no pool buffer free
  std::uint64_t driver_gaps = 0;  // frames the driver's sequence skipped
  std::uint64_t disconnects = 0;
  std::uint64_t reconnects = 0;
};

class V4l2Camera final : public Camera {
 public:
  static platform::Result<std::unique_ptr<V4l2Camera>> open(const V4l2Options& options,
                                                            std::unique_ptr<V4l2Kernel> kernel);
  ~V4l2Camera() override;

  std::string name() const override { return "v4l2:" + path_; }
  int width() const override { return options_.width; }
  int height() const override { return options_.height; }
  PixelFormat format() const override { return options_.live.output; }
  ReadResult read(Frame& frame, platform::TimeNs timeout_ns) override;

  bool streaming() const { return fd_ >= 0; }
  const V4l2Counters& counters() const { return counters_; }
  const platform::BufferPool& pool() const { return pool_; }

 private:
  struct Mapping {
    void* address = nullptr;
    std::size_t length = 0;
  };

  V4l2Camera(const V4l2Options& options, std::unique_ptr<V4l2Kernel> kernel);
  platform::Status start();
  void stop();
  platform::Status xioctl(unsigned long request, void* argument, const char* what);
  platform::Status set_control(std::uint32_t id, std::int32_t value, const char* what);
  ReadResult lose(std::string message);
  // Hands buffer `index` back to the driver; a failure there means the device is gone.
  std::optional<ReadResult> requeue(std::uint32_t index);

  V4l2Options options_;
  std::unique_ptr<V4l2Kernel> kernel_;
  std::string path_;
  int fd_ = -1;
  std::vector<Mapping> mappings_;
  std::uint32_t bytes_per_line_ = 0;
  std::uint32_t image_size_ = 0;
  camera::FrameConverter converter_;
  platform::BufferPool pool_;
  device::Backoff backoff_;
  bool ever_started_ = false;
  platform::TimeNs last_frame_ns_ = 0;
  std::optional<std::uint32_t> last_driver_sequence_;
  std::uint64_t next_sequence_ = 0;
  V4l2Counters counters_;
};

}  // namespace retrace::drivers::v4l2
