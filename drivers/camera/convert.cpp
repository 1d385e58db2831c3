// Camera pixel conversion into pool buffers.
#include "drivers/camera/convert.h"

#include <cstring>

#include <opencv2/imgproc.hpp>

#ifdef RETRACE_TURBOJPEG_ENABLED
#include <turbojpeg.h>
#endif

namespace retrace::drivers::camera {

using platform::make_error;

std::string_view source_format_name(SourceFormat format) {
  switch (format) {
    case SourceFormat::kYuyv:
      return "YUYV";
    case SourceFormat::kGray8:
      return "GREY";
    case SourceFormat::kMjpeg:
      return "MJPEG";
    case SourceFormat::kRgb8:
      return "RGB8";
    case SourceFormat::kBgr8:
      return "BGR8";
  }
  return "?";
}

bool supports(SourceFormat format) {
#ifdef RETRACE_TURBOJPEG_ENABLED
  (void)format;
  return true;
#else
  return format != SourceFormat::kMjpeg;
#endif
}

struct FrameConverter::Jpeg {
#ifdef RETRACE_TURBOJPEG_ENABLED
  tjhandle handle = tjInitDecompress();
  ~Jpeg() {
    if (handle) tjDestroy(handle);
  }
#endif
};

FrameConverter::FrameConverter() : jpeg_(std::make_unique<Jpeg>()) {}
FrameConverter::~FrameConverter() = default;

platform::Status FrameConverter::convert(const SourceImage& source, PixelFormat output,
                                         std::uint8_t* destination) {
  const int out_type = output == PixelFormat::kGray8 ? CV_8UC1 : CV_8UC3;
  cv::Mat target(source.height, source.width, out_type, destination);
  if (source.format == SourceFormat::kMjpeg) {
#ifdef RETRACE_TURBOJPEG_ENABLED
    if (!jpeg_->handle) return make_error("MJPEG: cannot create a JPEG decompressor: {}", tjGetErrorStr());
    int width = 0;
    int height = 0;
    int subsampling = 0;
    int colorspace = 0;
    auto* data = const_cast<unsigned char*>(source.data);  // libturbojpeg 2.1 takes non-const input
    const auto size = static_cast<unsigned long>(source.size);
    if (tjDecompressHeader3(jpeg_->handle, data, size, &width, &height, &subsampling, &colorspace) != 0) {
      return make_error("MJPEG: not a JPEG image ({} bytes): {}", source.size, tjGetErrorStr2(jpeg_->handle));
    }
    if (width != source.width || height != source.height) {
      return make_error("MJPEG: the image is {}x{}, the stream is {}x{}", width, height, source.width,
                        source.height);
    }
    const int pixel = output == PixelFormat::kGray8 ? TJPF_GRAY : TJPF_BGR;
    if (tjDecompress2(jpeg_->handle, data, size, destination, width, 0, height, pixel, 0) != 0 &&
        tjGetErrorCode(jpeg_->handle) == TJERR_FATAL) {
      // TJERR_WARNING (e.g. a truncated image that still decoded) keeps the pixels; fatal does not.
      return make_error("MJPEG: cannot decode the image: {}", tjGetErrorStr2(jpeg_->handle));
    }
    return {};
#else
    (void)target;
    return make_error(
        "MJPEG needs libturbojpeg, which this build was made without (apt-get install "
        "libturbojpeg0-dev and reconfigure)");
#endif
  }
  const int in_bpp = source.format == SourceFormat::kYuyv ? 2 : source.format == SourceFormat::kGray8 ? 1 : 3;
  const std::size_t row = static_cast<std::size_t>(source.width) * static_cast<std::size_t>(in_bpp);
  const std::size_t stride = source.stride == 0 ? row : source.stride;
  if (stride < row)
    return make_error("{}: row stride {} is less than a row ({} bytes)", source_format_name(source.format),
                      stride, row);
  const std::size_t needed = stride * static_cast<std::size_t>(source.height - 1) + row;
  if (source.size < needed) {
    return make_error("{}: {} bytes for a {}x{} image, expected at least {}",
                      source_format_name(source.format), source.size, source.width, source.height, needed);
  }
  const int in_type = in_bpp == 2 ? CV_8UC2 : in_bpp == 1 ? CV_8UC1 : CV_8UC3;
  const cv::Mat input(source.height, source.width, in_type, const_cast<std::uint8_t*>(source.data), stride);
  const bool gray = output == PixelFormat::kGray8;
  switch (source.format) {
    case SourceFormat::kYuyv:
      cv::cvtColor(input, target, gray ? cv::COLOR_YUV2GRAY_YUYV : cv::COLOR_YUV2BGR_YUYV);
      break;
    case SourceFormat::kGray8:
      if (gray)
        input.copyTo(target);
      else
        cv::cvtColor(input, target, cv::COLOR_GRAY2BGR);
      break;
    case SourceFormat::kRgb8:
      cv::cvtColor(input, target, gray ? cv::COLOR_RGB2GRAY : cv::COLOR_RGB2BGR);
      break;
    case SourceFormat::kBgr8:
      if (gray)
        cv::cvtColor(input, target, cv::COLOR_BGR2GRAY);
      else
        input.copyTo(target);
      break;
    case SourceFormat::kMjpeg:
      break;
  }
  // cvtColor and copyTo reuse `target` only when its size and type fit; they always do here, which
  // this checks so a wrong size can never silently land in a freshly allocated Mat.
  if (target.data != destination)
    return make_error("{}: conversion did not write the pool buffer", source_format_name(source.format));
  return {};
}

}  // namespace retrace::drivers::camera
