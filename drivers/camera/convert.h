// Conversion of what camera hardware delivers (YUYV, greyscale, MJPEG, packed RGB/BGR) into the
// pipeline's BGR8 / GRAY8, written straight into a pool buffer: OpenCV's cvtColor for the raw
// formats (a cv::Mat wrapping the destination, so no intermediate image), libturbojpeg for MJPEG.
//
// MJPEG needs libturbojpeg (RETRACE_TURBOJPEG_ENABLED); without it convert() refuses MJPEG with a
// message saying so, and supports() reports false.
//
// Thread-safety: one converter per camera thread (it keeps a JPEG decompressor).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string_view>

#include "drivers/camera/camera.h"
#include "platform/result.h"

namespace retrace::drivers::camera {

enum class SourceFormat { kYuyv, kGray8, kMjpeg, kRgb8, kBgr8 };

std::string_view source_format_name(SourceFormat format);
// Whether this build can convert `format` (MJPEG needs libturbojpeg).
bool supports(SourceFormat format);

struct SourceImage {
  SourceFormat format = SourceFormat::kYuyv;
  const std::uint8_t* data = nullptr;
  std::size_t size = 0;  // bytes valid at data (for MJPEG, the compressed size)
  int width = 0;
  int height = 0;
  std::size_t stride = 0;  // bytes per row of the raw formats; 0 = packed
};

class FrameConverter {
 public:
  FrameConverter();
  ~FrameConverter();
  FrameConverter(const FrameConverter&) = delete;
  FrameConverter& operator=(const FrameConverter&) = delete;

  // Converts `source` into `destination` (width * height * bytes_per_pixel(output) bytes, packed).
  // Fails for a short buffer, a JPEG that does not decode or has another size; the message says
  // which (the caller counts the frame as corrupt).
  platform::Status convert(const SourceImage& source, PixelFormat output, std::uint8_t* destination);

 private:
  struct Jpeg;
  std::unique_ptr<Jpeg> jpeg_;
};

}  // namespace retrace::drivers::camera
