// ReplayCamera: one camera of a Recording behind the Camera interface, so the pipeline cannot tell a
// replay from a live camera. Frames are paced by the ReplayClock shared with the recording's other
// devices; pixels are decoded straight into buffers of the camera's own BufferPool.
//
// Allocation: the steady state allocates nothing in this class (paths are built at construction, the
// encoded file is read with POSIX read() into a reused buffer, decoding targets the pool buffer).
// OpenCV's decoders themselves do allocate per image (decoder object, libpng/libjpeg state, row
// pointers); a zero-allocation decoder is a later concern, and a live camera does not decode at all.
//
// Errors: an image that cannot be read or decoded, or has the wrong size, yields kError naming the
// file; the frame is skipped (the next read() delivers the next one) and Frame::sequence keeps its
// recording index, so the gap is visible. The caller counts such errors.
//
// Thread-safety: read() from one thread (this camera's capture thread); the rest from any.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "drivers/camera/camera.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_clock.h"
#include "platform/buffer_pool.h"

namespace retrace::drivers::replay {

struct ReplayCameraOptions {
  // Buffers in the pool: frames the consumer may hold at once (plus one being filled).
  std::size_t pool_buffers = 4;
  PixelFormat format = PixelFormat::kBgr8;
  // When every buffer is lent out, read() polls for a returned one at this period (BufferPool has no
  // wait); the consumer holding all buffers is backpressure in as-fast-as-possible mode.
  platform::TimeNs pool_poll_ns = platform::kNsPerMs;
  // As a live driver does: a frame whose time has come while the consumer holds every buffer is
  // lost (a gap in Frame::sequence), not delivered late. On for recorded pace, where waiting would
  // hide an overloaded consumer; off for as-fast-as-possible, where waiting is the backpressure.
  bool drop_when_no_buffer = false;
};

class ReplayCamera final : public Camera {
 public:
  // `recording` and `clock` are borrowed and must outlive the camera. `camera` indexes
  // recording.info().cameras.
  ReplayCamera(const recording::Recording& recording, int camera, ReplayClock& clock,
               const ReplayCameraOptions& options = {}, const ReplayPasses& passes = {});

  std::string name() const override { return name_; }
  int width() const override { return width_; }
  int height() const override { return height_; }
  PixelFormat format() const override { return options_.format; }
  // Releases any buffer `frame` holds, then delivers the next frame once it is due. kTimeout if it is
  // not due (or no pool buffer frees up) within timeout_ns (negative: no limit); kEndOfStream after
  // the last frame (of the last pass); kError for an unreadable image, which is then skipped. Each
  // pass adds passes.offset_ns(pass) to the recorded times and continues Frame::sequence.
  ReadResult read(Frame& frame, platform::TimeNs timeout_ns) override;

  std::size_t frame_count() const { return entries_.size(); }
  std::size_t position() const { return next_; }
  const platform::BufferPool& pool() const { return pool_; }
  std::uint64_t dropped() const { return dropped_; }  // frames lost for want of a buffer

 private:
  struct Entry {
    platform::TimeNs t_ns = 0;
    std::string path;  // full path, built once
    int line = 0;      // frames.csv line, for messages
  };

  // Reads the whole file into encoded_ (reused; grows to the largest image, then stays).
  bool read_file(const std::string& path, std::string& error);

  const int camera_;
  const std::string name_;
  const int width_;
  const int height_;
  const ReplayCameraOptions options_;
  ReplayClock& clock_;
  std::vector<Entry> entries_;
  const ReplayPasses passes_;
  std::size_t next_ = 0;
  std::uint64_t dropped_ = 0;
  int pass_ = 0;
  std::vector<std::uint8_t> encoded_;
  std::size_t encoded_size_ = 0;
  platform::BufferPool pool_;
};

}  // namespace retrace::drivers::replay
