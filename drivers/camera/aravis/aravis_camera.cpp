// Aravis 0.8 cameras: GenICam set-up, the stream ring, pop + convert, faults and reconnects.
#include "drivers/camera/aravis/aravis_camera.h"

#include <algorithm>
#include <cstdlib>

#include <arv.h>
#include <fmt/format.h>

#include "platform/log.h"

namespace retrace::drivers::aravis {

using platform::make_error;
using platform::TimeNs;

namespace {

// Takes ownership of a GError and turns it into the message of a Status.
platform::Status check(GError*& error, const char* what) {
  if (error == nullptr) return {};
  std::string message = fmt::format("{}: {}", what, error->message);
  g_clear_error(&error);
  return platform::Error{std::move(message)};
}

std::optional<camera::SourceFormat> source_format(ArvPixelFormat format) {
  if (format == ARV_PIXEL_FORMAT_MONO_8) return camera::SourceFormat::kGray8;
  if (format == ARV_PIXEL_FORMAT_RGB_8_PACKED) return camera::SourceFormat::kRgb8;
  if (format == ARV_PIXEL_FORMAT_BGR_8_PACKED) return camera::SourceFormat::kBgr8;
  return std::nullopt;
}

const char* status_text(ArvBufferStatus status) {
  switch (status) {
    case ARV_BUFFER_STATUS_TIMEOUT:
      return "timed out before all packets arrived";
    case ARV_BUFFER_STATUS_MISSING_PACKETS:
      return "packets missing";
    case ARV_BUFFER_STATUS_WRONG_PACKET_ID:
      return "packet with a wrong id";
    case ARV_BUFFER_STATUS_SIZE_MISMATCH:
      return "image larger than the buffer";
    case ARV_BUFFER_STATUS_ABORTED:
      return "acquisition aborted";
    case ARV_BUFFER_STATUS_CLEARED:
      return "buffer cleared";
    default:
      return "incomplete buffer";
  }
}

void on_control_lost(ArvDevice*, gpointer self) { static_cast<std::atomic<bool>*>(self)->store(true); }

}  // namespace

void enable_fake_interface() { arv_enable_interface("Fake"); }

platform::Status load_options(const platform::ConfigTable& table, AravisOptions& options) {
  if (auto s = table.reject_unknown({"kind",
                                     "name",
                                     "camera",
                                     "serial",
                                     "pixel_format",
                                     "x",
                                     "y",
                                     "width",
                                     "height",
                                     "fps",
                                     "exposure_us",
                                     "gain",
                                     "stream_buffers",
                                     "packet_resend",
                                     "packet_socket",
                                     "socket_buffer_bytes",
                                     "packet_size",
                                     "output",
                                     "pool_buffers",
                                     "stall_timeout_ms",
                                     "reconnect_initial_ms",
                                     "reconnect_max_ms"});
      !s) {
    return s;
  }
  if (auto s = table.get("camera", options.camera); !s) return s;
  if (auto s = table.get("serial", options.serial); !s) return s;
  if (auto s = table.get("pixel_format", options.pixel_format); !s) return s;
  for (auto [key, value] : {std::pair<const char*, int*>{"x", &options.x},
                            {"y", &options.y},
                            {"width", &options.width},
                            {"height", &options.height},
                            {"stream_buffers", &options.stream_buffers},
                            {"socket_buffer_bytes", &options.socket_buffer_bytes},
                            {"packet_size", &options.packet_size}}) {
    if (auto s = table.get(key, *value); !s) return s;
    if (*value < 0)
      return make_error("{}: key '{}': expected a non-negative number", table.where(key), table.path(key));
  }
  for (auto [key, value] : {std::pair<const char*, std::optional<double>*>{"fps", &options.fps},
                            {"exposure_us", &options.exposure_us},
                            {"gain", &options.gain}}) {
    if (auto s = camera::get_optional(table, key, *value); !s) return s;
    if (*value && (**value < 0 || (**value == 0 && std::string_view(key) != "gain"))) {
      return make_error("{}: key '{}': expected a positive number", table.where(key), table.path(key));
    }
  }
  if (auto s = table.get("packet_resend", options.packet_resend); !s) return s;
  if (auto s = table.get("packet_socket", options.packet_socket); !s) return s;
  if (auto s = camera::load_live_options(table, options.live); !s) return s;
  static constexpr std::string_view kFormats[] = {"Mono8", "RGB8", "RGB8Packed", "BGR8", "BGR8Packed"};
  if (std::find(std::begin(kFormats), std::end(kFormats), options.pixel_format) == std::end(kFormats)) {
    return make_error("{}: key '{}': expected Mono8, RGB8(Packed) or BGR8(Packed), got \"{}\"",
                      table.where("pixel_format"), table.path("pixel_format"), options.pixel_format);
  }
  if (options.stream_buffers < 2) {
    return make_error("{}: key '{}': expected at least 2 stream buffers", table.where("stream_buffers"),
                      table.path("stream_buffers"));
  }
  return {};
}

AravisCamera::AravisCamera(const AravisOptions& options)
    : options_(options), id_(options.camera), backoff_(options.live.reconnect) {}

AravisCamera::~AravisCamera() { stop(); }

platform::Result<std::unique_ptr<AravisCamera>> AravisCamera::open(const AravisOptions& options) {
  std::unique_ptr<AravisCamera> camera(new AravisCamera(options));
  if (auto s = camera->start(); !s) return make_error("{}: {}", camera->name(), s.message());
  return camera;
}

platform::Status AravisCamera::start() {
  if (!options_.serial.empty()) {
    arv_update_device_list();
    id_.clear();
    for (unsigned i = 0; i < arv_get_n_devices(); ++i) {
      const char* serial = arv_get_device_serial_nbr(i);
      if (serial != nullptr && options_.serial == serial) id_ = arv_get_device_id(i);
    }
    if (id_.empty())
      return make_error("no camera with serial number '{}' among {} found", options_.serial,
                        arv_get_n_devices());
  }
  GError* error = nullptr;
  camera_ = arv_camera_new(id_.empty() ? nullptr : id_.c_str(), &error);
  if (auto s = check(error, "cannot open the camera"); !s || camera_ == nullptr) {
    g_clear_object(&camera_);
    return s ? make_error("cannot open the camera") : s;
  }
  auto fail = [this](platform::Status status) {
    stop();
    return status;
  };
  control_lost_ = false;
  control_lost_handler_ = g_signal_connect(arv_camera_get_device(camera_), "control-lost",
                                           G_CALLBACK(on_control_lost), &control_lost_);

  arv_camera_set_pixel_format_from_string(camera_, options_.pixel_format.c_str(), &error);
  if (auto s = check(error, "setting PixelFormat"); !s) return fail(s);
  const auto format = source_format(arv_camera_get_pixel_format(camera_, &error));
  if (auto s = check(error, "reading PixelFormat"); !s) return fail(s);
  if (!format)
    return fail(make_error("the camera took pixel format {} as something this driver cannot convert",
                           options_.pixel_format));
  source_format_ = *format;
  if (options_.width > 0 && options_.height > 0) {
    arv_camera_set_region(camera_, options_.x, options_.y, options_.width, options_.height, &error);
    if (auto s = check(error, "setting the region of interest"); !s) return fail(s);
  }
  int x = 0, y = 0, w = 0, h = 0;
  arv_camera_get_region(camera_, &x, &y, &w, &h, &error);
  if (auto s = check(error, "reading the region of interest"); !s) return fail(s);
  if ((options_.width > 0 && (w != options_.width || h != options_.height)) || w <= 0 || h <= 0) {
    return fail(
        make_error("the camera set a {}x{} region instead of {}x{}", w, h, options_.width, options_.height));
  }
  if (pool_ && (w != width_ || h != height_)) {
    return fail(make_error("the camera came back with a {}x{} region, it streamed {}x{} before", w, h, width_,
                           height_));
  }
  width_ = w;
  height_ = h;
  if (!pool_) {
    pool_ = std::make_unique<platform::BufferPool>(
        options_.live.pool_buffers, static_cast<std::size_t>(w) * static_cast<std::size_t>(h) *
                                        static_cast<std::size_t>(bytes_per_pixel(options_.live.output)));
  }
  if (options_.fps) {
    arv_camera_set_frame_rate(camera_, *options_.fps, &error);
    if (auto s = check(error, "setting AcquisitionFrameRate"); !s) return fail(s);
  }
  if (options_.exposure_us) {
    arv_camera_set_exposure_time(camera_, *options_.exposure_us, &error);
    if (auto s = check(error, "setting ExposureTime"); !s) return fail(s);
  }
  if (options_.gain) {
    arv_camera_set_gain(camera_, *options_.gain, &error);
    if (auto s = check(error, "setting Gain"); !s) return fail(s);
  }
  if (arv_camera_is_gv_device(camera_)) {
    if (options_.packet_size > 0) {
      arv_camera_gv_set_packet_size(camera_, options_.packet_size, &error);
      if (auto s = check(error, "setting GevSCPSPacketSize"); !s) return fail(s);
    } else {
      arv_camera_gv_auto_packet_size(camera_, &error);
      // The automatic size is an optimisation; the camera's default packet size still streams.
      if (auto s = check(error, "negotiating the packet size"); !s)
        platform::logger("camera.aravis")->warn("{}: {}", name(), s.message());
    }
  }
  if (options_.on_open) options_.on_open(camera_);

  const guint payload = arv_camera_get_payload(camera_, &error);
  payload_ = payload;
  if (auto s = check(error, "reading PayloadSize"); !s) return fail(s);
  if (arv_camera_is_gv_device(camera_)) {
    arv_camera_gv_set_stream_options(camera_, options_.packet_socket
                                                  ? ARV_GV_STREAM_OPTION_NONE
                                                  : ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
  }
  stream_ = arv_camera_create_stream(camera_, nullptr, nullptr, &error);
  if (auto s = check(error, "creating the stream"); !s || stream_ == nullptr)
    return fail(s ? make_error("creating the stream failed") : s);
  if (ARV_IS_GV_STREAM(stream_)) {
    g_object_set(
        stream_, "packet-resend",
        options_.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS : ARV_GV_STREAM_PACKET_RESEND_NEVER,
        nullptr);
    if (options_.socket_buffer_bytes > 0) {
      g_object_set(stream_, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_FIXED, "socket-buffer-size",
                   options_.socket_buffer_bytes, nullptr);
    }
  }
  for (int i = 0; i < options_.stream_buffers; ++i)
    arv_stream_push_buffer(stream_, arv_buffer_new(payload, nullptr));
  arv_camera_set_acquisition_mode(camera_, ARV_ACQUISITION_MODE_CONTINUOUS, &error);
  if (auto s = check(error, "setting AcquisitionMode"); !s) return fail(s);
  arv_camera_start_acquisition(camera_, &error);
  if (auto s = check(error, "starting the acquisition"); !s) return fail(s);
  last_frame_ns_ = platform::now_ns();
  last_frame_id_.reset();
  clock_.reset();
  device::report_opened(ever_started_, counters_.reconnects, "camera.aravis", name());
  return {};
}

void AravisCamera::stop() {
  if (camera_ == nullptr) return;
  GError* error = nullptr;
  arv_camera_stop_acquisition(camera_, &error);
  g_clear_error(&error);
  if (control_lost_handler_ != 0)
    g_signal_handler_disconnect(arv_camera_get_device(camera_), control_lost_handler_);
  control_lost_handler_ = 0;
  g_clear_object(&stream_);
  g_clear_object(&camera_);
}

ReadResult AravisCamera::lose(std::string message) {
  stop();
  return device::report_lost(backoff_, counters_.disconnects, "camera.aravis",
                             fmt::format("{}: {}", name(), message));
}

ReadResult AravisCamera::read(Frame& frame, TimeNs timeout_ns) {
  frame.buffer.release();
  if (camera_ == nullptr) {
    if (auto r = device::reconnect(backoff_, name(), timeout_ns, [this] { return start(); })) return *r;
  }
  if (control_lost_) return lose("the control connection was lost");
  const TimeNs stall_left = last_frame_ns_ + options_.live.stall_timeout_ns - platform::now_ns();
  const TimeNs wait = std::max<TimeNs>(0, timeout_ns < 0 ? stall_left : std::min(timeout_ns, stall_left));
  ArvBuffer* buffer = arv_stream_timeout_pop_buffer(stream_, static_cast<guint64>(wait / 1000));
  const TimeNs now = platform::now_ns();
  if (buffer == nullptr) {
    if (now - last_frame_ns_ >= options_.live.stall_timeout_ns) {
      return lose(fmt::format("no frame for {} ms (camera hung or unplugged?)",
                              platform::ns_to_ms(options_.live.stall_timeout_ns)));
    }
    return {ReadStatus::kTimeout, {}};
  }
  last_frame_ns_ = now;
  const std::uint64_t frame_id = arv_buffer_get_frame_id(buffer);
  if (last_frame_id_ && frame_id > *last_frame_id_ + 1) {
    counters_.camera_gaps += frame_id - *last_frame_id_ - 1;
    next_sequence_ += frame_id - *last_frame_id_ - 1;
  }
  last_frame_id_ = frame_id;
  const std::uint64_t sequence = next_sequence_++;

  std::string problem;
  platform::PooledBuffer pixels;
  const ArvBufferStatus status = arv_buffer_get_status(buffer);
  if (status != ARV_BUFFER_STATUS_SUCCESS) {
    ++counters_.corrupt;
    problem = fmt::format("corrupt frame: {}", status_text(status));
  } else if (arv_buffer_get_image_width(buffer) != width_ || arv_buffer_get_image_height(buffer) != height_) {
    ++counters_.corrupt;
    problem = fmt::format("corrupt frame: {}x{}, the stream is {}x{}", arv_buffer_get_image_width(buffer),
                          arv_buffer_get_image_height(buffer), width_, height_);
  } else if (!(pixels = pool_->acquire())) {
    ++counters_.dropped;
    problem = "dropped a frame: the consumer holds every pool buffer";
  } else {
    camera::SourceImage source;
    source.format = source_format_;
    // The image part, without chunk data or other parts a camera may append.
    source.data = static_cast<const std::uint8_t*>(arv_buffer_get_image_data(buffer, &source.size));
    // A completed buffer holds the whole payload: GVSP and U3V streams mark short transfers as
    // MISSING_PACKETS / SIZE_MISMATCH. Aravis 0.8.26's fake camera leaves the received size at 0
    // when a fill-pattern callback fills the buffer, so 0 is taken as "not reported".
    if (source.size == 0) source.size = payload_;
    source.width = width_;
    source.height = height_;
    if (auto s = converter_.convert(source, options_.live.output, pixels.data()); !s) {
      ++counters_.corrupt;
      problem = fmt::format("corrupt frame: {}", s.message());
    }
  }
  const guint64 device_ns = arv_buffer_get_timestamp(buffer);
  arv_stream_push_buffer(stream_, buffer);
  if (!problem.empty())
    return {ReadStatus::kError, fmt::format("{}: frame {}: {}", name(), sequence, problem)};

  const std::uint64_t steps_before = clock_.steps();
  const TimeNs t_sensor = device_ns != 0 ? clock_.map(static_cast<TimeNs>(device_ns), now) : now;
  if (clock_.steps() != steps_before) {
    platform::logger("camera.aravis")
        ->warn("{}: frame {}: the camera's clock stepped {} by {:.3f} s (PTP, or its clock was set); frames are "
               "timed from this one on",
               name(), sequence, clock_.last_step_ns() > 0 ? "forward" : "back",
               platform::ns_to_seconds(std::abs(clock_.last_step_ns())));
  }
  camera::deliver(frame, sequence, options_.live, width_, height_, now, t_sensor, std::move(pixels));
  ++counters_.frames;
  return {ReadStatus::kOk, {}};
}

}  // namespace retrace::drivers::aravis
