// libcamera streaming: configuration, request ring, completion hand-over, conversion, reconnects.
#include "drivers/camera/libcamera/libcamera_camera.h"

#include <algorithm>
#include <chrono>
#include <cstring>

#include <fmt/format.h>
#include <libcamera/libcamera.h>
#include <sys/mman.h>

namespace retrace::drivers::libcam {

using platform::make_error;
using platform::TimeNs;

namespace {

struct FormatChoice {
  const char* name;
  libcamera::PixelFormat format;
  camera::SourceFormat source;
};

const FormatChoice* find_format(const std::string& name) {
  // libcamera's RGB888 is DRM's: B, G, R in memory order, which is OpenCV's BGR.
  static const FormatChoice kFormats[] = {
      {"YUYV", libcamera::formats::YUYV, camera::SourceFormat::kYuyv},
      {"R8", libcamera::formats::R8, camera::SourceFormat::kGray8},
      {"RGB888", libcamera::formats::RGB888, camera::SourceFormat::kBgr8}};
  for (const auto& f : kFormats) {
    if (name == f.name) return &f;
  }
  return nullptr;
}

}  // namespace

platform::Status load_options(const platform::ConfigTable& table, LibcameraOptions& options) {
  if (auto s = table.reject_unknown({"kind", "name", "camera", "pixel_format", "width", "height", "fps",
                                     "exposure_us", "gain", "buffers", "output", "pool_buffers",
                                     "stall_timeout_ms", "reconnect_initial_ms", "reconnect_max_ms"});
      !s) {
    return s;
  }
  if (auto s = table.get("camera", options.camera); !s) return s;
  if (auto s = table.get("pixel_format", options.pixel_format); !s) return s;
  if (auto s = table.get("width", options.width); !s) return s;
  if (auto s = table.get("height", options.height); !s) return s;
  if (auto s = table.get("buffers", options.buffers); !s) return s;
  if (auto s = camera::get_optional(table, "fps", options.fps); !s) return s;
  if (auto s = camera::get_optional(table, "exposure_us", options.exposure_us); !s) return s;
  if (auto s = camera::get_optional(table, "gain", options.gain); !s) return s;
  if (auto s = camera::load_live_options(table, options.live); !s) return s;
  if (!find_format(options.pixel_format)) {
    return make_error("{}: key '{}': expected \"YUYV\", \"R8\" or \"RGB888\", got \"{}\"",
                      table.where("pixel_format"), table.path("pixel_format"), options.pixel_format);
  }
  if (options.width <= 0 || options.height <= 0) {
    return make_error("{}: keys 'width'/'height': expected a positive size", table.where("width"));
  }
  if ((options.fps && *options.fps <= 0) || (options.exposure_us && *options.exposure_us <= 0) ||
      options.buffers < 2) {
    return make_error("{}: fps and exposure_us must be positive and buffers at least 2", table.where());
  }
  return {};
}

platform::Result<std::vector<std::string>> list_cameras() {
  libcamera::CameraManager manager;
  if (const int r = manager.start(); r != 0)
    return make_error("libcamera: the camera manager did not start: {}", std::strerror(-r));
  std::vector<std::string> ids;
  for (const auto& camera : manager.cameras()) ids.push_back(camera->id());
  manager.stop();
  return ids;
}

LibcameraCamera::LibcameraCamera(const LibcameraOptions& options)
    : options_(options),
      id_(options.camera),
      pool_(options.live.pool_buffers, static_cast<std::size_t>(options.width) *
                                           static_cast<std::size_t>(options.height) *
                                           static_cast<std::size_t>(bytes_per_pixel(options.live.output))),
      backoff_(options.live.reconnect) {}

LibcameraCamera::~LibcameraCamera() { stop(); }

platform::Result<std::unique_ptr<LibcameraCamera>> LibcameraCamera::open(const LibcameraOptions& options) {
  std::unique_ptr<LibcameraCamera> camera(new LibcameraCamera(options));
  if (auto s = camera->start(); !s) return make_error("{}: {}", camera->name(), s.message());
  return camera;
}

platform::Status LibcameraCamera::start() {
  const FormatChoice* choice = find_format(options_.pixel_format);
  if (!choice) return make_error("unknown pixel format '{}'", options_.pixel_format);
  source_format_ = choice->source;
  manager_ = std::make_unique<libcamera::CameraManager>();
  if (const int r = manager_->start(); r != 0) {
    manager_.reset();
    return make_error("the camera manager did not start: {}", std::strerror(-r));
  }
  auto fail = [this](platform::Status status) {
    stop();
    return status;
  };
  const auto cameras = manager_->cameras();
  if (cameras.empty()) return fail(make_error("libcamera finds no camera"));
  camera_ = options_.camera.empty() ? cameras.front() : manager_->get(options_.camera);
  if (!camera_) return fail(make_error("no camera '{}' (libcamera has {})", options_.camera, cameras.size()));
  id_ = camera_->id();
  if (camera_->acquire() != 0) {
    camera_.reset();
    return fail(make_error("the camera is in use by another process"));
  }
  disconnected_ = false;
  camera_->disconnected.connect(this, &LibcameraCamera::on_disconnected);

  std::unique_ptr<libcamera::CameraConfiguration> config =
      camera_->generateConfiguration({libcamera::StreamRole::Viewfinder});
  if (!config || config->empty()) return fail(make_error("the camera has no viewfinder configuration"));
  libcamera::StreamConfiguration& stream_config = config->at(0);
  stream_config.pixelFormat = choice->format;
  stream_config.size =
      libcamera::Size(static_cast<unsigned>(options_.width), static_cast<unsigned>(options_.height));
  stream_config.bufferCount = static_cast<unsigned>(options_.buffers);
  const auto validation = config->validate();
  if (validation == libcamera::CameraConfiguration::Invalid)
    return fail(make_error("the camera rejects {}", stream_config.toString()));
  if (validation == libcamera::CameraConfiguration::Adjusted &&
      (stream_config.pixelFormat != choice->format ||
       static_cast<int>(stream_config.size.width) != options_.width ||
       static_cast<int>(stream_config.size.height) != options_.height)) {
    return fail(make_error("the camera offers {} instead of {} {}x{}", stream_config.toString(),
                           options_.pixel_format, options_.width, options_.height));
  }
  if (camera_->configure(config.get()) != 0)
    return fail(make_error("configuring {} failed", stream_config.toString()));
  stride_ = stream_config.stride;
  stream_ = stream_config.stream();

  allocator_ = std::make_unique<libcamera::FrameBufferAllocator>(camera_);
  if (allocator_->allocate(stream_) < 0) return fail(make_error("allocating frame buffers failed"));
  for (const auto& buffer : allocator_->buffers(stream_)) {
    const libcamera::FrameBuffer::Plane& plane = buffer->planes().front();
    void* address = ::mmap(nullptr, plane.length, PROT_READ, MAP_SHARED, plane.fd.get(), plane.offset);
    if (address == MAP_FAILED)
      return fail(make_error("mmap of a frame buffer failed: {}", std::strerror(errno)));
    planes_[buffer.get()] = {address, plane.length};
    std::unique_ptr<libcamera::Request> request = camera_->createRequest();
    if (!request || request->addBuffer(stream_, buffer.get()) != 0)
      return fail(make_error("creating a request failed"));
    requests_.push_back(std::move(request));
  }
  camera_->requestCompleted.connect(this, &LibcameraCamera::on_request_completed);

  libcamera::ControlList controls;
  if (options_.fps) {
    const auto duration_us = static_cast<std::int64_t>(1e6 / *options_.fps);
    const std::int64_t limits[2] = {duration_us, duration_us};
    controls.set(libcamera::controls::FrameDurationLimits, libcamera::Span<const std::int64_t, 2>(limits));
  }
  if (options_.exposure_us) controls.set(libcamera::controls::ExposureTime, *options_.exposure_us);
  if (options_.gain) controls.set(libcamera::controls::AnalogueGain, static_cast<float>(*options_.gain));
  if (camera_->start(&controls) != 0) return fail(make_error("starting the camera failed"));
  for (auto& request : requests_) {
    if (camera_->queueRequest(request.get()) != 0) return fail(make_error("queueing a request failed"));
  }
  last_frame_ns_ = platform::now_ns();
  device::report_opened(ever_started_, counters_.reconnects, "camera.libcamera", name());
  return {};
}

void LibcameraCamera::stop() {
  if (camera_) {
    camera_->stop();
    camera_->requestCompleted.disconnect(this);
    camera_->disconnected.disconnect(this);
  }
  {
    std::lock_guard lock(mutex_);
    completed_.clear();
  }
  requests_.clear();
  for (const auto& [buffer, plane] : planes_) ::munmap(plane.address, plane.length);
  planes_.clear();
  allocator_.reset();
  if (camera_) camera_->release();
  camera_.reset();
  stream_ = nullptr;
  if (manager_) manager_->stop();
  manager_.reset();
}

void LibcameraCamera::on_request_completed(libcamera::Request* request) {
  if (request->status() == libcamera::Request::RequestCancelled) return;
  {
    std::lock_guard lock(mutex_);
    completed_.push_back(request);
  }
  completed_cv_.notify_one();
}

void LibcameraCamera::on_disconnected() {
  disconnected_ = true;
  completed_cv_.notify_one();
}

ReadResult LibcameraCamera::lose(std::string message) {
  stop();
  return device::report_lost(backoff_, counters_.disconnects, "camera.libcamera",
                             fmt::format("{}: {}", name(), message));
}

ReadResult LibcameraCamera::read(Frame& frame, TimeNs timeout_ns) {
  frame.buffer.release();
  if (!camera_) {
    if (auto r = device::reconnect(backoff_, name(), timeout_ns, [this] { return start(); })) return *r;
  }
  const TimeNs stall_left = last_frame_ns_ + options_.live.stall_timeout_ns - platform::now_ns();
  const TimeNs wait = std::max<TimeNs>(0, timeout_ns < 0 ? stall_left : std::min(timeout_ns, stall_left));
  libcamera::Request* request = nullptr;
  {
    std::unique_lock lock(mutex_);
    completed_cv_.wait_for(lock, std::chrono::nanoseconds(wait),
                           [this] { return !completed_.empty() || disconnected_; });
    if (!completed_.empty()) {
      request = completed_.front();
      completed_.pop_front();
    }
  }
  if (disconnected_) return lose("the camera was disconnected");
  const TimeNs now = platform::now_ns();
  if (request == nullptr) {
    if (now - last_frame_ns_ >= options_.live.stall_timeout_ns) {
      return lose(fmt::format("no frame for {} ms (camera hung?)",
                              platform::ns_to_ms(options_.live.stall_timeout_ns)));
    }
    return {ReadStatus::kTimeout, {}};
  }
  last_frame_ns_ = now;
  libcamera::FrameBuffer* buffer = request->buffers().begin()->second;
  const libcamera::FrameMetadata& metadata = buffer->metadata();
  const std::uint64_t sequence = next_sequence_++;
  std::string problem;
  platform::PooledBuffer pixels;
  if (metadata.status != libcamera::FrameMetadata::FrameSuccess) {
    ++counters_.corrupt;
    problem = "corrupt frame: libcamera reports it incomplete";
  } else if (!(pixels = pool_.acquire())) {
    ++counters_.dropped;
    problem = "dropped a frame: the consumer holds every pool buffer";
  } else {
    const Plane& plane = planes_[buffer];
    camera::SourceImage source;
    source.format = source_format_;
    source.data = static_cast<const std::uint8_t*>(plane.address);
    source.size = std::min<std::size_t>(
        plane.length, metadata.planes().empty() ? plane.length : metadata.planes()[0].bytesused);
    source.width = options_.width;
    source.height = options_.height;
    source.stride = stride_;
    if (auto s = converter_.convert(source, options_.live.output, pixels.data()); !s) {
      ++counters_.corrupt;
      problem = fmt::format("corrupt frame: {}", s.message());
    }
  }
  const auto sensor_ns = static_cast<TimeNs>(metadata.timestamp);
  request->reuse(libcamera::Request::ReuseBuffers);
  if (camera_->queueRequest(request) != 0) return lose("queueing a request again failed");
  if (!problem.empty())
    return {ReadStatus::kError, fmt::format("{}: frame {}: {}", name(), sequence, problem)};
  camera::deliver(frame, sequence, options_.live, options_.width, options_.height, now,
                  sensor_ns > 0 ? sensor_ns : now, std::move(pixels));
  ++counters_.frames;
  return {ReadStatus::kOk, {}};
}

}  // namespace retrace::drivers::libcam
