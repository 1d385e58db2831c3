// ReplayCamera: decodes recorded images into pool buffers at the recording's pace.
#include "drivers/camera/replay/replay_camera.h"

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <optional>

#include <fcntl.h>
#include <opencv2/imgcodecs.hpp>
#include <sys/stat.h>
#include <unistd.h>

namespace retrace::drivers::replay {
namespace {

struct ImageSize {
  int width = 0;
  int height = 0;
};

std::uint32_t be16(const std::uint8_t* p) { return (std::uint32_t{p[0]} << 8) | p[1]; }
std::uint32_t be32(const std::uint8_t* p) { return (be16(p) << 16) | be16(p + 2); }

// The size stated in a PNG or JPEG header, without decoding. This is needed because cv::imdecode
// into a caller's Mat leaves that Mat untouched when it finds no decoder or cannot read the header,
// which would be indistinguishable from success (the buffer still holds an older frame's pixels);
// failures after the header make OpenCV release the Mat, which read() does detect.
std::optional<ImageSize> probe_size(const std::uint8_t* data, std::size_t size) {
  static constexpr std::uint8_t kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (size >= 24 && std::memcmp(data, kPng, 8) == 0 && std::memcmp(data + 12, "IHDR", 4) == 0) {
    const std::uint32_t width = be32(data + 16);
    const std::uint32_t height = be32(data + 20);
    if (width == 0 || height == 0 || width > 65535 || height > 65535) return std::nullopt;
    return ImageSize{static_cast<int>(width), static_cast<int>(height)};
  }
  if (size >= 4 && data[0] == 0xFF && data[1] == 0xD8) {
    std::size_t pos = 2;
    while (pos + 4 <= size) {
      if (data[pos] != 0xFF) return std::nullopt;
      const std::uint8_t marker = data[pos + 1];
      if (marker == 0xFF) {  // fill byte
        ++pos;
        continue;
      }
      if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD8)) {  // markers without a length
        pos += 2;
        continue;
      }
      const std::size_t length = be16(data + pos + 2);
      if (length < 2) return std::nullopt;
      const bool start_of_frame =
          marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
      if (start_of_frame) {
        if (pos + 9 > size || length < 7) return std::nullopt;
        const std::uint32_t height = be16(data + pos + 5);
        const std::uint32_t width = be16(data + pos + 7);
        if (width == 0 || height == 0) return std::nullopt;
        return ImageSize{static_cast<int>(width), static_cast<int>(height)};
      }
      pos += 2 + length;
    }
  }
  return std::nullopt;
}

}  // namespace

ReplayCamera::ReplayCamera(const recording::Recording& recording, int camera, ReplayClock& clock,
                           const ReplayCameraOptions& options, const ReplayPasses& passes)
    : camera_(camera),
      name_(recording.info().cameras.at(static_cast<std::size_t>(camera)).name),
      width_(recording.info().cameras.at(static_cast<std::size_t>(camera)).width),
      height_(recording.info().cameras.at(static_cast<std::size_t>(camera)).height),
      options_(options),
      clock_(clock),
      passes_(passes),
      pool_(options.pool_buffers, static_cast<std::size_t>(width_) * static_cast<std::size_t>(height_) *
                                      static_cast<std::size_t>(bytes_per_pixel(options.format))) {
  for (const auto& entry : recording.frames()) {
    if (entry.camera != camera) continue;
    entries_.push_back(
        {entry.t_ns, (std::filesystem::path(recording.directory()) / entry.file).string(), entry.line});
  }
}

bool ReplayCamera::read_file(const std::string& path, std::string& error) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    error = std::strerror(errno);
    return false;
  }
  struct stat info {};
  if (::fstat(fd, &info) != 0 || info.st_size <= 0) {
    error = info.st_size == 0 ? "empty file" : std::strerror(errno);
    ::close(fd);
    return false;
  }
  const auto size = static_cast<std::size_t>(info.st_size);
  if (encoded_.size() < size) encoded_.resize(size);
  std::size_t done = 0;
  while (done < size) {
    const ssize_t n = ::read(fd, encoded_.data() + done, size - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      error = n < 0 ? std::strerror(errno) : "file shrank while reading";
      ::close(fd);
      return false;
    }
    done += static_cast<std::size_t>(n);
  }
  ::close(fd);
  encoded_size_ = size;
  return true;
}

ReadResult ReplayCamera::read(Frame& frame, platform::TimeNs timeout_ns) {
  // The caller's previous frame is handed back first, so a consumer reusing one Frame needs one
  // buffer, not two.
  frame.buffer.release();
  platform::PooledBuffer buffer;
  platform::TimeNs t_ns = 0;
  for (;;) {
    if (next_ >= entries_.size()) {
      if (entries_.empty() || passes_.last(pass_)) return {ReadStatus::kEndOfStream, {}};
      ++pass_;
      next_ = 0;
    }
    t_ns = entries_[next_].t_ns + passes_.offset_ns(pass_);
    if (!clock_.wait_until(t_ns, timeout_ns)) return {ReadStatus::kTimeout, {}};
    buffer = pool_.acquire();
    if (buffer || !options_.drop_when_no_buffer) break;
    ++dropped_;  // its time has passed with nowhere to put it: lost, as in a live driver
    ++next_;
  }
  const Entry& entry = entries_[next_];

  // Waiting for a buffer is real waiting (for the consumer), so it uses the real clock, not the
  // replay clock's source.
  const platform::TimeNs pool_wait_start = platform::now_ns();
  while (!buffer) {
    if (timeout_ns >= 0 && platform::now_ns() - pool_wait_start >= timeout_ns)
      return {ReadStatus::kTimeout, {}};
    platform::sleep_until_ns(platform::now_ns() + options_.pool_poll_ns);
    buffer = pool_.acquire();
  }

  const std::size_t index = next_++;
  std::string error;
  if (!read_file(entry.path, error)) {
    return {ReadStatus::kError,
            fmt::format("{} (frames.csv:{}): cannot read the image: {}", entry.path, entry.line, error)};
  }
  const auto stated = probe_size(encoded_.data(), encoded_size_);
  if (!stated) {
    return {ReadStatus::kError,
            fmt::format("{} (frames.csv:{}): not a PNG or JPEG image, or its header is damaged", entry.path,
                        entry.line)};
  }
  if (stated->width != width_ || stated->height != height_) {
    return {ReadStatus::kError,
            fmt::format("{} (frames.csv:{}): image is {}x{}, camera '{}' is {}x{}", entry.path, entry.line,
                        stated->width, stated->height, name_, width_, height_)};
  }
  const int type = options_.format == PixelFormat::kGray8 ? CV_8UC1 : CV_8UC3;
  const int flags = (options_.format == PixelFormat::kGray8 ? cv::IMREAD_GRAYSCALE : cv::IMREAD_COLOR) |
                    cv::IMREAD_IGNORE_ORIENTATION;
  // The destination wraps the pool buffer; imdecode keeps it when size and type match, so the
  // pixels land in the buffer directly. A different size makes OpenCV allocate a new Mat, which is
  // how a wrong-sized image is detected.
  cv::Mat target(height_, width_, type, buffer.data());
  const cv::Mat encoded(1, static_cast<int>(encoded_size_), CV_8UC1, encoded_.data());
  try {
    cv::imdecode(encoded, flags, &target);
  } catch (const cv::Exception& e) {
    return {ReadStatus::kError,
            fmt::format("{} (frames.csv:{}): cannot decode the image: {}", entry.path, entry.line, e.what())};
  }
  if (target.empty()) {
    return {ReadStatus::kError,
            fmt::format("{} (frames.csv:{}): cannot decode the image", entry.path, entry.line)};
  }
  if (target.cols != width_ || target.rows != height_ || target.data != buffer.data()) {
    return {ReadStatus::kError,
            fmt::format("{} (frames.csv:{}): image is {}x{}, camera '{}' is {}x{}", entry.path, entry.line,
                        target.cols, target.rows, name_, width_, height_)};
  }
  frame.sequence = index + static_cast<std::size_t>(pass_) * entries_.size();
  frame.camera = camera_;
  frame.t_sensor_ns = t_ns;
  frame.t_capture_ns = platform::now_ns();
  frame.width = width_;
  frame.height = height_;
  frame.format = options_.format;
  frame.buffer = std::move(buffer);
  return {ReadStatus::kOk, {}};
}

}  // namespace retrace::drivers::replay
