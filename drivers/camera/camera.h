// Camera: the interface every image source implements (V4L2, Aravis, libcamera, recording replay).
// A Frame borrows its pixels from the camera's fixed BufferPool, so the frame path allocates nothing
// in steady state; the buffer returns to the pool when the Frame is destroyed.
#pragma once

#include <cstdint>
#include <string>

#include <opencv2/core/mat.hpp>

#include "drivers/read_result.h"
#include "platform/buffer_pool.h"
#include "platform/clock.h"

namespace retrace::drivers {

enum class PixelFormat { kGray8, kBgr8 };

constexpr int bytes_per_pixel(PixelFormat format) { return format == PixelFormat::kGray8 ? 1 : 3; }

struct Frame {
  std::uint64_t sequence = 0;        // per camera, from 0, no gaps unless frames were dropped
  int camera = 0;                    // index of the camera in the rig / recording
  platform::TimeNs t_capture_ns = 0; // when the pipeline received it, on platform::now_ns()'s clock
  platform::TimeNs t_sensor_ns = 0;  // the device's (or recording's) own timestamp of exposure
  int width = 0;
  int height = 0;
  PixelFormat format = PixelFormat::kBgr8;
  platform::PooledBuffer buffer;     // width * height * bytes_per_pixel(format) bytes, rows packed

  // A view of the pixels (no copy); valid while this Frame holds its buffer.
  cv::Mat image() {
    return cv::Mat(height, width, format == PixelFormat::kGray8 ? CV_8UC1 : CV_8UC3, buffer.data());
  }
};

class Camera {
 public:
  virtual ~Camera() = default;
  virtual std::string name() const = 0;
  virtual int width() const = 0;
  virtual int height() const = 0;
  virtual PixelFormat format() const = 0;
  // Waits up to timeout_ns for the next frame. kEndOfStream only from finite sources (replay).
  virtual ReadResult read(Frame& frame, platform::TimeNs timeout_ns) = 0;
};

}  // namespace retrace::drivers
