// V4L2 mmap streaming: negotiation, the buffer ring, dequeue + convert, faults and reconnects.
#include "drivers/camera/v4l2/v4l2_camera.h"

#include <algorithm>
#include <cerrno>
#include <cstring>

#include <fcntl.h>
#include <fmt/format.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include "platform/log.h"

namespace retrace::drivers::v4l2 {

using platform::make_error;
using platform::TimeNs;

namespace {

constexpr int kMinBuffers = 4;

class SystemKernel final : public V4l2Kernel {
 public:
  int open(const std::string& path) override { return ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC); }
  int close(int fd) override { return ::close(fd); }
  int ioctl(int fd, unsigned long request, void* argument) override {
    int r = 0;
    do {
      r = ::ioctl(fd, request, argument);
    } while (r < 0 && errno == EINTR);
    return r;
  }
  void* mmap(std::size_t length, int fd, off_t offset) override {
    return ::mmap(nullptr, length, PROT_READ | PROT_WRITE, MAP_SHARED, fd, offset);
  }
  int munmap(void* address, std::size_t length) override { return ::munmap(address, length); }
  int poll(int fd, int timeout_ms) override {
    pollfd pfd{fd, POLLIN, 0};
    const int r = ::poll(&pfd, 1, timeout_ms);
    if (r > 0 && (pfd.revents & (POLLERR | POLLHUP | POLLNVAL)) != 0 && (pfd.revents & POLLIN) == 0) {
      // A gone device polls as an error; DQBUF then reports ENODEV, which read() handles.
      return 1;
    }
    return r;
  }
};

std::uint32_t fourcc_of(camera::SourceFormat format) {
  switch (format) {
    case camera::SourceFormat::kMjpeg:
      return V4L2_PIX_FMT_MJPEG;
    case camera::SourceFormat::kGray8:
      return V4L2_PIX_FMT_GREY;
    default:
      return V4L2_PIX_FMT_YUYV;
  }
}

std::string fourcc_text(std::uint32_t fourcc) {
  std::string out;
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>((fourcc >> (8 * i)) & 0xFF);
    out += (c >= 0x20 && c < 0x7F) ? c : '?';
  }
  return out;
}

int poll_ms(TimeNs timeout_ns) {
  if (timeout_ns < 0) return -1;
  return static_cast<int>(
      std::min<TimeNs>((timeout_ns + platform::kNsPerMs - 1) / platform::kNsPerMs, 1 << 30));
}

}  // namespace

std::unique_ptr<V4l2Kernel> system_kernel() { return std::make_unique<SystemKernel>(); }

std::string resolve_device(const std::string& device) {
  if (device.empty() || device.front() == '/' || device.front() == '.') return device;
  return "/dev/v4l/by-id/" + device;
}

platform::Status load_options(const platform::ConfigTable& table, V4l2Options& options) {
  if (auto s = table.reject_unknown({"kind", "name", "device", "pixel_format", "width", "height", "fps",
                                     "buffers", "exposure_us", "gain", "output", "pool_buffers",
                                     "stall_timeout_ms", "reconnect_initial_ms", "reconnect_max_ms"});
      !s) {
    return s;
  }
  std::string format = options.pixel_format == camera::SourceFormat::kMjpeg   ? "mjpeg"
                       : options.pixel_format == camera::SourceFormat::kGray8 ? "grey"
                                                                              : "yuyv";
  if (auto s = table.get("device", options.device); !s) return s;
  if (auto s = table.get("pixel_format", format); !s) return s;
  if (auto s = table.get("width", options.width); !s) return s;
  if (auto s = table.get("height", options.height); !s) return s;
  if (auto s = table.get("fps", options.fps); !s) return s;
  if (auto s = table.get("buffers", options.buffers); !s) return s;
  if (auto s = camera::get_optional(table, "exposure_us", options.exposure_us); !s) return s;
  if (auto s = camera::get_optional(table, "gain", options.gain); !s) return s;
  if (options.exposure_us && *options.exposure_us <= 0) {
    return make_error("{}: key '{}': expected a positive exposure in microseconds",
                      table.where("exposure_us"), table.path("exposure_us"));
  }
  if (auto s = camera::load_live_options(table, options.live); !s) return s;
  if (format == "yuyv")
    options.pixel_format = camera::SourceFormat::kYuyv;
  else if (format == "mjpeg")
    options.pixel_format = camera::SourceFormat::kMjpeg;
  else if (format == "grey")
    options.pixel_format = camera::SourceFormat::kGray8;
  else {
    return make_error("{}: key '{}': expected \"yuyv\", \"mjpeg\" or \"grey\", got \"{}\"",
                      table.where("pixel_format"), table.path("pixel_format"), format);
  }
  if (!camera::supports(options.pixel_format)) {
    return make_error("{}: key '{}': MJPEG needs libturbojpeg, which this build was made without",
                      table.where("pixel_format"), table.path("pixel_format"));
  }
  if (options.device.empty()) {
    return make_error("{}: key '{}': expected a device path or a /dev/v4l/by-id name", table.where("device"),
                      table.path("device"));
  }
  if (options.width <= 0 || options.height <= 0 || options.width % 2 != 0) {
    return make_error("{}: keys 'width'/'height': expected a positive size with an even width, got {}x{}",
                      table.where("width"), options.width, options.height);
  }
  if (options.fps <= 0) {
    return make_error("{}: key '{}': expected a positive frame rate", table.where("fps"), table.path("fps"));
  }
  if (options.buffers < kMinBuffers || options.buffers > 32) {
    return make_error("{}: key '{}': expected {}..32 driver buffers", table.where("buffers"),
                      table.path("buffers"), kMinBuffers);
  }
  return {};
}

V4l2Camera::V4l2Camera(const V4l2Options& options, std::unique_ptr<V4l2Kernel> kernel)
    : options_(options),
      kernel_(std::move(kernel)),
      path_(resolve_device(options.device)),
      pool_(options.live.pool_buffers, static_cast<std::size_t>(options.width) *
                                           static_cast<std::size_t>(options.height) *
                                           static_cast<std::size_t>(bytes_per_pixel(options.live.output))),
      backoff_(options.live.reconnect) {}

V4l2Camera::~V4l2Camera() { stop(); }

platform::Result<std::unique_ptr<V4l2Camera>> V4l2Camera::open(const V4l2Options& options,
                                                               std::unique_ptr<V4l2Kernel> kernel) {
  if (options.buffers < kMinBuffers)
    return make_error("v4l2: at least {} driver buffers are needed", kMinBuffers);
  std::unique_ptr<V4l2Camera> camera(new V4l2Camera(options, std::move(kernel)));
  if (auto s = camera->start(); !s) return make_error("{}: {}", camera->name(), s.message());
  return camera;
}

platform::Status V4l2Camera::xioctl(unsigned long request, void* argument, const char* what) {
  if (kernel_->ioctl(fd_, request, argument) == 0) return {};
  return make_error("{} failed: {}", what, std::strerror(errno));
}

platform::Status V4l2Camera::set_control(std::uint32_t id, std::int32_t value, const char* what) {
  v4l2_control control{};
  control.id = id;
  control.value = value;
  if (kernel_->ioctl(fd_, VIDIOC_S_CTRL, &control) == 0) return {};
  return make_error("setting {} to {} failed: {}", what, value, std::strerror(errno));
}

platform::Status V4l2Camera::start() {
  fd_ = kernel_->open(path_);
  if (fd_ < 0) return make_error("cannot open the device: {}", std::strerror(errno));
  auto fail = [this](platform::Status status) {
    stop();
    return status;
  };

  v4l2_capability caps{};
  if (auto s = xioctl(VIDIOC_QUERYCAP, &caps, "VIDIOC_QUERYCAP (not a V4L2 device?)"); !s) return fail(s);
  const std::uint32_t device_caps =
      (caps.capabilities & V4L2_CAP_DEVICE_CAPS) ? caps.device_caps : caps.capabilities;
  if (!(device_caps & V4L2_CAP_VIDEO_CAPTURE))
    return fail(make_error("'{}' is not a video capture device", reinterpret_cast<const char*>(caps.card)));
  if (!(device_caps & V4L2_CAP_STREAMING))
    return fail(make_error("'{}' does not support streaming I/O", reinterpret_cast<const char*>(caps.card)));

  v4l2_format format{};
  format.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  format.fmt.pix.width = static_cast<std::uint32_t>(options_.width);
  format.fmt.pix.height = static_cast<std::uint32_t>(options_.height);
  format.fmt.pix.pixelformat = fourcc_of(options_.pixel_format);
  format.fmt.pix.field = V4L2_FIELD_ANY;
  if (auto s = xioctl(VIDIOC_S_FMT, &format, "VIDIOC_S_FMT"); !s) return fail(s);
  // Drivers adjust what they cannot do instead of failing; taking that silently would feed the
  // pipeline images of another size than its calibration.
  if (format.fmt.pix.pixelformat != fourcc_of(options_.pixel_format)) {
    return fail(make_error("the device offers pixel format {} instead of {}",
                           fourcc_text(format.fmt.pix.pixelformat),
                           fourcc_text(fourcc_of(options_.pixel_format))));
  }
  if (static_cast<int>(format.fmt.pix.width) != options_.width ||
      static_cast<int>(format.fmt.pix.height) != options_.height) {
    return fail(make_error("the device offers {}x{} instead of {}x{} in {}", format.fmt.pix.width,
                           format.fmt.pix.height, options_.width, options_.height,
                           fourcc_text(format.fmt.pix.pixelformat)));
  }
  bytes_per_line_ = format.fmt.pix.bytesperline;
  image_size_ = format.fmt.pix.sizeimage;

  v4l2_streamparm parm{};
  parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  parm.parm.capture.timeperframe.numerator = 1000;
  parm.parm.capture.timeperframe.denominator = static_cast<std::uint32_t>(options_.fps * 1000.0 + 0.5);
  if (kernel_->ioctl(fd_, VIDIOC_S_PARM, &parm) != 0) {
    platform::logger("camera.v4l2")
        ->warn("{}: cannot set {} fps ({}); the device keeps its rate", name(), options_.fps,
               std::strerror(errno));
  }
  if (options_.exposure_us) {
    if (auto s = set_control(V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL, "manual exposure"); !s)
      return fail(s);
    // V4L2_CID_EXPOSURE_ABSOLUTE counts 100 us units.
    if (auto s =
            set_control(V4L2_CID_EXPOSURE_ABSOLUTE, std::max(1, *options_.exposure_us / 100), "exposure");
        !s)
      return fail(s);
  }
  if (options_.gain) {
    if (auto s = set_control(V4L2_CID_GAIN, *options_.gain, "gain"); !s) return fail(s);
  }

  v4l2_requestbuffers request{};
  request.count = static_cast<std::uint32_t>(options_.buffers);
  request.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  request.memory = V4L2_MEMORY_MMAP;
  if (auto s = xioctl(VIDIOC_REQBUFS, &request, "VIDIOC_REQBUFS"); !s) return fail(s);
  if (request.count < kMinBuffers) {
    return fail(
        make_error("the driver granted {} buffers, at least {} are needed", request.count, kMinBuffers));
  }
  for (std::uint32_t i = 0; i < request.count; ++i) {
    v4l2_buffer buffer{};
    buffer.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buffer.memory = V4L2_MEMORY_MMAP;
    buffer.index = i;
    if (auto s = xioctl(VIDIOC_QUERYBUF, &buffer, "VIDIOC_QUERYBUF"); !s) return fail(s);
    void* address = kernel_->mmap(buffer.length, fd_, static_cast<off_t>(buffer.m.offset));
    if (address == MAP_FAILED)
      return fail(make_error("mmap of buffer {} failed: {}", i, std::strerror(errno)));
    mappings_.push_back({address, buffer.length});
    if (auto s = xioctl(VIDIOC_QBUF, &buffer, "VIDIOC_QBUF"); !s) return fail(s);
  }
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (auto s = xioctl(VIDIOC_STREAMON, &type, "VIDIOC_STREAMON"); !s) return fail(s);
  last_frame_ns_ = platform::now_ns();
  last_driver_sequence_.reset();
  device::report_opened(ever_started_, counters_.reconnects, "camera.v4l2", name());
  return {};
}

void V4l2Camera::stop() {
  if (fd_ < 0) return;
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  (void)kernel_->ioctl(fd_, VIDIOC_STREAMOFF, &type);
  for (const auto& m : mappings_) kernel_->munmap(m.address, m.length);
  mappings_.clear();
  v4l2_requestbuffers release{};
  release.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  release.memory = V4L2_MEMORY_MMAP;
  (void)kernel_->ioctl(fd_, VIDIOC_REQBUFS, &release);
  kernel_->close(fd_);
  fd_ = -1;
}

ReadResult V4l2Camera::lose(std::string message) {
  stop();
  return device::report_lost(backoff_, counters_.disconnects, "camera.v4l2",
                             fmt::format("{}: {}", name(), message));
}

std::optional<ReadResult> V4l2Camera::requeue(std::uint32_t index) {
  v4l2_buffer buffer{};
  buffer.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  buffer.memory = V4L2_MEMORY_MMAP;
  buffer.index = index;
  if (kernel_->ioctl(fd_, VIDIOC_QBUF, &buffer) == 0) return std::nullopt;
  return lose(fmt::format("VIDIOC_QBUF failed: {}", std::strerror(errno)));
}

ReadResult V4l2Camera::read(Frame& frame, TimeNs timeout_ns) {
  frame.buffer.release();
  if (fd_ < 0) {
    if (auto r = device::reconnect(backoff_, name(), timeout_ns, [this] { return start(); })) return *r;
  }
  const TimeNs now = platform::now_ns();
  // Poll no longer than the stall deadline, so a hung camera is noticed within one read().
  const TimeNs stall_left = last_frame_ns_ + options_.live.stall_timeout_ns - now;
  const TimeNs wait = timeout_ns < 0 ? stall_left : std::min(timeout_ns, stall_left);
  const int ready = kernel_->poll(fd_, poll_ms(std::max<TimeNs>(wait, 0)));
  if (ready < 0 && errno != EINTR) return lose(fmt::format("poll failed: {}", std::strerror(errno)));
  if (ready <= 0) {
    if (platform::now_ns() - last_frame_ns_ >= options_.live.stall_timeout_ns) {
      return lose(fmt::format("no frame for {} ms (camera hung?)",
                              platform::ns_to_ms(options_.live.stall_timeout_ns)));
    }
    return {ReadStatus::kTimeout, {}};
  }

  v4l2_buffer buffer{};
  buffer.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  buffer.memory = V4L2_MEMORY_MMAP;
  if (kernel_->ioctl(fd_, VIDIOC_DQBUF, &buffer) != 0) {
    const int e = errno;
    if (e == EAGAIN) return {ReadStatus::kTimeout, {}};
    if (e == EIO) {
      ++counters_.io_errors;
      return {ReadStatus::kError,
              fmt::format("{}: VIDIOC_DQBUF: {} (transient; frame skipped)", name(), std::strerror(e))};
    }
    return lose(fmt::format("VIDIOC_DQBUF failed: {}", std::strerror(e)));
  }
  const TimeNs dequeued = platform::now_ns();
  last_frame_ns_ = dequeued;
  if (buffer.index >= mappings_.size()) {
    return lose(fmt::format("the driver returned buffer {} of {}", buffer.index, mappings_.size()));
  }
  if (last_driver_sequence_ && buffer.sequence > *last_driver_sequence_ + 1) {
    const std::uint32_t gap = buffer.sequence - *last_driver_sequence_ - 1;
    counters_.driver_gaps += gap;
    next_sequence_ += gap;
  }
  last_driver_sequence_ = buffer.sequence;
  const std::uint64_t sequence = next_sequence_++;

  std::string problem;
  platform::PooledBuffer pixels;
  if (buffer.flags & V4L2_BUF_FLAG_ERROR) {
    ++counters_.corrupt;
    problem = "the driver flagged the frame as corrupt";
  } else if (!(pixels = pool_.acquire())) {
    ++counters_.dropped;
    problem = "dropped a frame: the consumer holds every pool buffer";
  } else {
    camera::SourceImage source;
    source.format = options_.pixel_format;
    source.data = static_cast<const std::uint8_t*>(mappings_[buffer.index].address);
    source.size = std::min<std::size_t>(buffer.bytesused, mappings_[buffer.index].length);
    source.width = options_.width;
    source.height = options_.height;
    source.stride = options_.pixel_format == camera::SourceFormat::kMjpeg ? 0 : bytes_per_line_;
    if (auto s = converter_.convert(source, options_.live.output, pixels.data()); !s) {
      ++counters_.corrupt;
      problem = fmt::format("corrupt frame: {}", s.message());
    }
  }
  if (auto lost = requeue(buffer.index)) return *lost;
  if (!problem.empty())
    return {ReadStatus::kError, fmt::format("{}: frame {}: {}", name(), sequence, problem)};

  const bool monotonic = (buffer.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
  const TimeNs sensor_time = monotonic
                                 ? static_cast<TimeNs>(buffer.timestamp.tv_sec) * platform::kNsPerSecond +
                                       static_cast<TimeNs>(buffer.timestamp.tv_usec) * 1000
                                 : dequeued;
  camera::deliver(frame, sequence, options_.live, options_.width, options_.height, dequeued, sensor_time,
                  std::move(pixels));
  ++counters_.frames;
  return {ReadStatus::kOk, {}};
}

}  // namespace retrace::drivers::v4l2
