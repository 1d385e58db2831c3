// AravisCamera: GigE Vision and USB3 Vision cameras through Aravis 0.8.
//
// Open: by Aravis device id or name ("Basler-21234567", "Fake_1", an IP address) or by serial
// number (looked up in Aravis' device list); pixel format (GenICam names: Mono8, RGB8, BGR8 and
// their *Packed spellings), region of interest, frame rate, exposure and gain are set through the
// camera's GenICam features and an error names the feature that refused; a stream with its own
// ring of Aravis buffers is created, with (GigE only) packet resend on/off, a fixed socket buffer
// size and the packet size (auto-negotiated unless given).
//
// read(): pops a filled Aravis buffer with the timeout, converts it into a pool buffer and pushes
// the Aravis buffer back at once. Frame::t_sensor_ns is the camera's own timestamp (its tick
// counter in ns) mapped onto the pipeline clock by device::ClockMapper; Frame::sequence follows
// the camera's frame id, so frames lost on the wire show as gaps.
//
// Faults: a buffer Aravis did not complete (missing packets, timeout, size mismatch) is a corrupt
// frame: counted, skipped, kError; the control connection lost (Aravis' control-lost signal), or
// no frame for stall_timeout: the camera is closed and reopened with backoff.
//
// Thread-safety: read() from one thread; the control-lost flag is set from Aravis' thread.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "drivers/camera/camera.h"
#include "drivers/camera/convert.h"
#include "drivers/camera/live_options.h"
#include "drivers/device/reconnect.h"
#include "platform/buffer_pool.h"
#include "platform/config.h"
#include "platform/result.h"

typedef struct _ArvCamera ArvCamera;
typedef struct _ArvStream ArvStream;

namespace retrace::drivers::aravis {

struct AravisOptions {
  std::string camera;  // Aravis id or name; empty with serial set, or: the first camera
  std::string serial;  // serial number, looked up in the device list
  std::string pixel_format = "Mono8";
  int x = 0, y = 0;  // region of interest; width/height 0 = the sensor's full size
  int width = 0, height = 0;
  std::optional<double> fps;  // unset: the camera's current rate
  std::optional<double> exposure_us;
  std::optional<double> gain;
  int stream_buffers = 8;       // Aravis buffers in the stream ring
  bool packet_resend = true;    // GigE: ask the camera to resend lost packets
  int socket_buffer_bytes = 0;  // GigE: fixed receive socket buffer; 0 = Aravis' automatic size
  int packet_size = 0;          // GigE: 0 = negotiate the largest that passes
  // GigE: receive through a Linux packet socket (a memory-mapped ring, fewer copies) where Aravis can
  // open one (it needs CAP_NET_RAW), else through a UDP socket. false: always the UDP socket, for
  // systems where the packet socket delivers nothing (qemu-user, docs/cross-build.md).
  bool packet_socket = true;
  camera::LiveOptions live;
  // Called after every (re)open with the Aravis camera, before streaming starts: for tests (a fake
  // camera's fill pattern) and vendor features the options do not cover. Not read from config.
  std::function<void(ArvCamera*)> on_open;
};

// Reads a [cameras.*] table of kind aravis: camera, serial, pixel_format, x, y, width, height, fps,
// exposure_us, gain, stream_buffers, packet_resend, packet_socket, socket_buffer_bytes, packet_size, output,
// pool_buffers, stall_timeout_ms, reconnect_initial_ms, reconnect_max_ms.
platform::Status load_options(const platform::ConfigTable& table, AravisOptions& options);

// Makes Aravis' in-process fake camera ("Fake_1") visible to open(); tests call it once.
void enable_fake_interface();

struct AravisCounters {
  std::uint64_t frames = 0;
  std::uint64_t corrupt = 0;      // incomplete or mis-sized Aravis buffers
  std::uint64_t dropped = 0;      // no pool buffer free
  std::uint64_t camera_gaps = 0;  // frame ids skipped
  std::uint64_t disconnects = 0;
  std::uint64_t reconnects = 0;
};

class AravisCamera final : public Camera {
 public:
  static platform::Result<std::unique_ptr<AravisCamera>> open(const AravisOptions& options);
  ~AravisCamera() override;

  std::string name() const override { return "aravis:" + id_; }
  int width() const override { return width_; }
  int height() const override { return height_; }
  PixelFormat format() const override { return options_.live.output; }
  ReadResult read(Frame& frame, platform::TimeNs timeout_ns) override;

  bool streaming() const { return camera_ != nullptr; }
  const AravisCounters& counters() const { return counters_; }
  // The open camera (nullptr while reconnecting), for tests.
  ArvCamera* arv_camera() const { return camera_; }
  // Simulates the control channel going away (Aravis' control-lost signal does this).
  void mark_control_lost() { control_lost_ = true; }

 private:
  explicit AravisCamera(const AravisOptions& options);
  platform::Status start();
  void stop();
  ReadResult lose(std::string message);

  AravisOptions options_;
  std::string id_;
  int width_ = 0;
  int height_ = 0;
  std::size_t payload_ = 0;  // bytes of an Aravis buffer
  camera::SourceFormat source_format_ = camera::SourceFormat::kGray8;
  ArvCamera* camera_ = nullptr;
  ArvStream* stream_ = nullptr;
  unsigned long control_lost_handler_ = 0;
  std::atomic<bool> control_lost_{false};
  std::unique_ptr<platform::BufferPool> pool_;  // sized once the camera told its region
  camera::FrameConverter converter_;
  device::Backoff backoff_;
  device::ClockMapper clock_;
  bool ever_started_ = false;
  platform::TimeNs last_frame_ns_ = 0;
  std::optional<std::uint64_t> last_frame_id_;
  std::uint64_t next_sequence_ = 0;
  AravisCounters counters_;
};

}  // namespace retrace::drivers::aravis
