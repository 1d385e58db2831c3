// V4l2Camera against a fake V4L2 driver that plays the kernel side of the ioctl protocol (QUERYCAP,
// S_FMT, S_PARM, S_CTRL, REQBUFS, QUERYBUF, QBUF/DQBUF, STREAMON/OFF) with mmap-able buffers, and
// injects the faults (corrupt buffers, EIO, ENODEV, a hung camera); and against a real device when
// one exists.
#include <cerrno>
#include <deque>
#include <filesystem>
#include <map>
#include <thread>

#include <gtest/gtest.h>
#include <linux/videodev2.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sys/mman.h>

#include "drivers/camera/v4l2/v4l2_camera.h"
#include "platform/config.h"
#include "tests/support/test_support.h"

namespace retrace::drivers::v4l2 {
namespace {

using platform::kNsPerMs;

constexpr int kFd = 42;
constexpr std::uint32_t kPadding = 64;  // bytes of padding the fake driver adds to every row

class FakeDriver final : public V4l2Kernel {
 public:
  bool plugged = true;
  int next_dqbuf_errno = 0;
  std::vector<std::string> calls;
  std::map<std::uint32_t, std::int32_t> controls;
  std::uint32_t fourcc = 0;
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::uint32_t bytes_per_line = 0;
  bool streaming = false;
  double fps = 0;
  std::vector<std::vector<std::uint8_t>> buffers;
  std::deque<std::uint32_t> queued;
  struct Done {
    std::uint32_t index;
    std::uint32_t bytes;
    std::uint32_t flags;
    std::uint32_t sequence;
    timeval timestamp;
  };
  std::deque<Done> done;
  std::uint32_t sequence = 0;

  // The camera captures a frame into the next queued buffer.
  bool produce(const std::vector<std::uint8_t>& bytes, platform::TimeNs t_ns, std::uint32_t flags = 0,
               std::uint32_t skip = 0) {
    if (queued.empty() || !streaming) return false;
    const std::uint32_t index = queued.front();
    queued.pop_front();
    std::copy(bytes.begin(),
              bytes.begin() + static_cast<std::ptrdiff_t>(std::min(bytes.size(), buffers[index].size())),
              buffers[index].begin());
    sequence += skip;
    timeval tv{static_cast<time_t>(t_ns / platform::kNsPerSecond),
               static_cast<suseconds_t>((t_ns % platform::kNsPerSecond) / 1000)};
    done.push_back({index, static_cast<std::uint32_t>(bytes.size()),
                    flags | V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC, sequence++, tv});
    return true;
  }

  int open(const std::string& path) override {
    calls.push_back("open " + path);
    if (!plugged) {
      errno = ENOENT;
      return -1;
    }
    return kFd;
  }
  int close(int) override {
    calls.push_back("close");
    streaming = false;
    queued.clear();
    done.clear();
    return 0;
  }
  void* mmap(std::size_t length, int, off_t offset) override {
    const auto index = static_cast<std::size_t>(offset >> 12);
    if (index >= buffers.size() || length != buffers[index].size()) {
      errno = EINVAL;
      return MAP_FAILED;
    }
    return buffers[index].data();
  }
  int munmap(void*, std::size_t) override { return 0; }
  int poll(int, int timeout_ms) override {
    if (!done.empty() || !plugged) return 1;
    std::this_thread::sleep_for(std::chrono::milliseconds(std::min(timeout_ms < 0 ? 50 : timeout_ms, 50)));
    return 0;
  }
  int ioctl(int, unsigned long request, void* argument) override {
    if (!plugged) {
      errno = ENODEV;
      return -1;
    }
    switch (request) {
      case VIDIOC_QUERYCAP: {
        calls.push_back("QUERYCAP");
        auto* caps = static_cast<v4l2_capability*>(argument);
        std::strcpy(reinterpret_cast<char*>(caps->card), "Fake UVC");
        caps->capabilities = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING | V4L2_CAP_DEVICE_CAPS;
        caps->device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
        return 0;
      }
      case VIDIOC_S_FMT: {
        calls.push_back("S_FMT");
        auto& pix = static_cast<v4l2_format*>(argument)->fmt.pix;
        // Like real drivers: unsupported requests are adjusted, not refused.
        if (pix.pixelformat != V4L2_PIX_FMT_YUYV && pix.pixelformat != V4L2_PIX_FMT_MJPEG &&
            pix.pixelformat != V4L2_PIX_FMT_GREY) {
          pix.pixelformat = V4L2_PIX_FMT_YUYV;
        }
        if (!((pix.width == 64 && pix.height == 48) || (pix.width == 640 && pix.height == 480))) {
          pix.width = 640;
          pix.height = 480;
        }
        const std::uint32_t bpp = pix.pixelformat == V4L2_PIX_FMT_GREY ? 1 : 2;
        pix.bytesperline = pix.pixelformat == V4L2_PIX_FMT_MJPEG ? 0 : pix.width * bpp + kPadding;
        pix.sizeimage = pix.pixelformat == V4L2_PIX_FMT_MJPEG ? pix.width * pix.height * 2
                                                              : pix.bytesperline * pix.height;
        fourcc = pix.pixelformat;
        width = pix.width;
        height = pix.height;
        bytes_per_line = pix.bytesperline;
        return 0;
      }
      case VIDIOC_S_PARM: {
        calls.push_back("S_PARM");
        const auto& tpf = static_cast<v4l2_streamparm*>(argument)->parm.capture.timeperframe;
        fps = static_cast<double>(tpf.denominator) / tpf.numerator;
        return 0;
      }
      case VIDIOC_S_CTRL: {
        const auto* control = static_cast<v4l2_control*>(argument);
        controls[control->id] = control->value;
        return 0;
      }
      case VIDIOC_REQBUFS: {
        auto* request_buffers = static_cast<v4l2_requestbuffers*>(argument);
        calls.push_back("REQBUFS " + std::to_string(request_buffers->count));
        buffers.assign(request_buffers->count,
                       std::vector<std::uint8_t>(fourcc == V4L2_PIX_FMT_MJPEG ? width * height * 2
                                                                              : bytes_per_line * height));
        return 0;
      }
      case VIDIOC_QUERYBUF: {
        auto* b = static_cast<v4l2_buffer*>(argument);
        if (b->index >= buffers.size()) {
          errno = EINVAL;
          return -1;
        }
        b->length = static_cast<std::uint32_t>(buffers[b->index].size());
        b->m.offset = b->index << 12;
        return 0;
      }
      case VIDIOC_QBUF: {
        const auto* b = static_cast<v4l2_buffer*>(argument);
        if (b->index >= buffers.size()) {
          errno = EINVAL;
          return -1;
        }
        queued.push_back(b->index);
        return 0;
      }
      case VIDIOC_DQBUF: {
        if (next_dqbuf_errno != 0) {
          errno = next_dqbuf_errno;
          next_dqbuf_errno = 0;
          return -1;
        }
        if (done.empty()) {
          errno = EAGAIN;
          return -1;
        }
        const Done d = done.front();
        done.pop_front();
        auto* b = static_cast<v4l2_buffer*>(argument);
        b->index = d.index;
        b->bytesused = d.bytes;
        b->flags = d.flags;
        b->sequence = d.sequence;
        b->timestamp = d.timestamp;
        return 0;
      }
      case VIDIOC_STREAMON:
        calls.push_back("STREAMON");
        streaming = true;
        return 0;
      case VIDIOC_STREAMOFF:
        calls.push_back("STREAMOFF");
        streaming = false;
        return 0;
      default:
        errno = ENOTTY;
        return -1;
    }
  }
};

V4l2Options small(camera::SourceFormat format, PixelFormat output = PixelFormat::kBgr8) {
  V4l2Options options;
  options.device = "usb-Fake_UVC-video-index0";
  options.pixel_format = format;
  options.width = 64;
  options.height = 48;
  options.fps = 15;
  options.live.output = output;
  options.live.reconnect.initial_ns = 5 * kNsPerMs;
  options.live.reconnect.max_ns = 20 * kNsPerMs;
  return options;
}

struct Rig {
  FakeDriver* driver = nullptr;
  std::unique_ptr<V4l2Camera> camera;
};

Rig open_rig(const V4l2Options& options) {
  auto driver = std::make_unique<FakeDriver>();
  Rig rig;
  rig.driver = driver.get();
  auto camera = V4l2Camera::open(options, std::move(driver));
  EXPECT_TRUE(camera) << camera.message();
  if (camera) rig.camera = std::move(camera).value();
  return rig;
}

std::vector<std::uint8_t> random_bytes(std::size_t n, std::mt19937_64& rng) {
  std::vector<std::uint8_t> out(n);
  for (auto& b : out) b = static_cast<std::uint8_t>(rng());
  return out;
}

// A padded raw image: `row` payload bytes per row, then kPadding bytes of junk.
std::vector<std::uint8_t> padded(const cv::Mat& packed, std::mt19937_64& rng) {
  const std::size_t row = packed.cols * packed.elemSize();
  std::vector<std::uint8_t> out;
  for (int y = 0; y < packed.rows; ++y) {
    out.insert(out.end(), packed.ptr<std::uint8_t>(y), packed.ptr<std::uint8_t>(y) + row);
    auto junk = random_bytes(kPadding, rng);
    out.insert(out.end(), junk.begin(), junk.end());
  }
  return out;
}

TEST(V4l2, NegotiatesAndStreamsYuyvIntoBgr) {
  auto rng = testing::seeded_rng(21);
  V4l2Options options = small(camera::SourceFormat::kYuyv);
  options.exposure_us = 8000;
  options.gain = 12;
  Rig rig = open_rig(options);
  ASSERT_TRUE(rig.camera);
  const auto& calls = rig.driver->calls;
  ASSERT_GE(calls.size(), 6u);
  EXPECT_EQ(calls[0], "open /dev/v4l/by-id/usb-Fake_UVC-video-index0");
  EXPECT_EQ(calls[1], "QUERYCAP");
  EXPECT_EQ(calls[2], "S_FMT");
  EXPECT_EQ(calls[3], "S_PARM");
  EXPECT_EQ(calls[4], "REQBUFS 4");
  EXPECT_EQ(calls.back(), "STREAMON");
  EXPECT_DOUBLE_EQ(rig.driver->fps, 15.0);
  EXPECT_EQ(rig.driver->controls[V4L2_CID_EXPOSURE_AUTO], V4L2_EXPOSURE_MANUAL);
  EXPECT_EQ(rig.driver->controls[V4L2_CID_EXPOSURE_ABSOLUTE], 80);
  EXPECT_EQ(rig.driver->controls[V4L2_CID_GAIN], 12);
  EXPECT_EQ(rig.driver->queued.size(), 4u);

  cv::Mat yuyv(48, 64, CV_8UC2);
  rng.seed(testing::test_seed(21));
  for (int y = 0; y < yuyv.rows; ++y) {
    for (int x = 0; x < yuyv.cols * 2; ++x) yuyv.ptr<std::uint8_t>(y)[x] = static_cast<std::uint8_t>(rng());
  }
  cv::Mat expected;
  cv::cvtColor(yuyv, expected, cv::COLOR_YUV2BGR_YUYV);
  const platform::TimeNs stamp = platform::now_ns() - 5 * kNsPerMs;
  ASSERT_TRUE(rig.driver->produce(padded(yuyv, rng), stamp));
  Frame frame;
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 0u);
  EXPECT_EQ(frame.t_sensor_ns / 1000, stamp / 1000);  // timeval has microseconds
  EXPECT_GE(frame.t_capture_ns, frame.t_sensor_ns);
  EXPECT_EQ(cv::norm(frame.image(), expected, cv::NORM_INF), 0.0);
  EXPECT_EQ(rig.driver->queued.size(), 4u);  // handed back at once
}

TEST(V4l2, GreyIsCopiedRowByRowWithoutThePadding) {
  auto rng = testing::seeded_rng(22);
  Rig rig = open_rig(small(camera::SourceFormat::kGray8, PixelFormat::kGray8));
  ASSERT_TRUE(rig.camera);
  cv::Mat grey(48, 64, CV_8UC1);
  cv::randu(grey, 0, 256);
  ASSERT_TRUE(rig.driver->produce(padded(grey, rng), platform::now_ns()));
  Frame frame;
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(cv::norm(frame.image(), grey, cv::NORM_INF), 0.0);
}

TEST(V4l2, MjpegIsDecodedAndCorruptJpegsAreCounted) {
  if (!camera::supports(camera::SourceFormat::kMjpeg)) GTEST_SKIP() << "built without libturbojpeg";
  Rig rig = open_rig(small(camera::SourceFormat::kMjpeg));
  ASSERT_TRUE(rig.camera);
  cv::Mat image(48, 64, CV_8UC3);
  for (int y = 0; y < 48; ++y) {
    for (int x = 0; x < 64; ++x) image.at<cv::Vec3b>(y, x) = cv::Vec3b(x * 4, y * 5, 128);
  }
  std::vector<std::uint8_t> jpeg;
  ASSERT_TRUE(cv::imencode(".jpg", image, jpeg, {cv::IMWRITE_JPEG_QUALITY, 95}));
  const cv::Mat reference = cv::imdecode(jpeg, cv::IMREAD_COLOR);

  std::vector<std::uint8_t> garbage(jpeg.size(), 0x5A);
  ASSERT_TRUE(rig.driver->produce(garbage, platform::now_ns()));
  ASSERT_TRUE(rig.driver->produce(jpeg, platform::now_ns()));
  Frame frame;
  const ReadResult bad = rig.camera->read(frame, 100 * kNsPerMs);
  ASSERT_EQ(bad.status, ReadStatus::kError);
  EXPECT_NE(bad.message.find("corrupt frame: MJPEG"), std::string::npos) << bad.message;
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 1u);
  // Two JPEG decoders may round the IDCT differently by a level or two.
  EXPECT_LE(cv::norm(frame.image(), reference, cv::NORM_INF), 4.0);
  EXPECT_EQ(rig.camera->counters().corrupt, 1u);
  EXPECT_EQ(rig.camera->counters().frames, 1u);
}

TEST(V4l2, ADriverThatSubstitutesTheSizeIsRefused) {
  V4l2Options options = small(camera::SourceFormat::kYuyv);
  options.width = 1280;
  options.height = 720;
  auto camera = V4l2Camera::open(options, std::make_unique<FakeDriver>());
  ASSERT_FALSE(camera);
  EXPECT_NE(camera.message().find("offers 640x480 instead of 1280x720 in YUYV"), std::string::npos)
      << camera.message();
}

TEST(V4l2, FlaggedBuffersAndEioAreSkippedNotFatal) {
  auto rng = testing::seeded_rng(23);
  Rig rig = open_rig(small(camera::SourceFormat::kGray8, PixelFormat::kGray8));
  ASSERT_TRUE(rig.camera);
  const auto bytes = random_bytes(48 * (64 + kPadding), rng);
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns(), V4L2_BUF_FLAG_ERROR));
  Frame frame;
  ReadResult r = rig.camera->read(frame, 100 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("flagged the frame as corrupt"), std::string::npos) << r.message;
  EXPECT_EQ(rig.driver->queued.size(), 4u);

  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns()));
  rig.driver->next_dqbuf_errno = EIO;
  r = rig.camera->read(frame, 100 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("transient"), std::string::npos) << r.message;
  EXPECT_TRUE(rig.camera->streaming());
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(rig.camera->counters().corrupt, 1u);
  EXPECT_EQ(rig.camera->counters().io_errors, 1u);

  // A frame too short for its size is corrupt too.
  ASSERT_TRUE(rig.driver->produce(std::vector<std::uint8_t>(100, 1), platform::now_ns()));
  r = rig.camera->read(frame, 100 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("100 bytes for a 64x48 image"), std::string::npos) << r.message;
}

TEST(V4l2, DriverSequenceGapsShowInTheFrameSequence) {
  auto rng = testing::seeded_rng(24);
  Rig rig = open_rig(small(camera::SourceFormat::kGray8, PixelFormat::kGray8));
  ASSERT_TRUE(rig.camera);
  const auto bytes = random_bytes(48 * (64 + kPadding), rng);
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns()));
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns(), 0, 3));
  Frame frame;
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 0u);
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 4u);
  EXPECT_EQ(rig.camera->counters().driver_gaps, 3u);
}

TEST(V4l2, AFullPoolDropsTheFrame) {
  auto rng = testing::seeded_rng(25);
  V4l2Options options = small(camera::SourceFormat::kGray8, PixelFormat::kGray8);
  options.live.pool_buffers = 1;
  Rig rig = open_rig(options);
  ASSERT_TRUE(rig.camera);
  const auto bytes = random_bytes(48 * (64 + kPadding), rng);
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns()));
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns()));
  Frame held;
  ASSERT_EQ(rig.camera->read(held, 100 * kNsPerMs).status, ReadStatus::kOk);
  Frame second;
  const ReadResult r = rig.camera->read(second, 100 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("consumer holds every pool buffer"), std::string::npos) << r.message;
  EXPECT_EQ(rig.camera->counters().dropped, 1u);
  EXPECT_EQ(rig.driver->queued.size(), 4u);
}

TEST(V4l2, UnpluggedCameraIsReportedAndReconnectedWithBackoff) {
  auto rng = testing::seeded_rng(26);
  Rig rig = open_rig(small(camera::SourceFormat::kGray8, PixelFormat::kGray8));
  ASSERT_TRUE(rig.camera);
  const auto bytes = random_bytes(48 * (64 + kPadding), rng);
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns()));
  Frame frame;
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);

  rig.driver->plugged = false;
  ReadResult r = rig.camera->read(frame, 100 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("No such device; reconnecting"), std::string::npos) << r.message;
  EXPECT_FALSE(rig.camera->streaming());
  int failed_attempts = 0;
  for (int i = 0; i < 20 && failed_attempts < 2; ++i) {
    r = rig.camera->read(frame, 30 * kNsPerMs);
    if (r.status == ReadStatus::kError) {
      ++failed_attempts;
      EXPECT_NE(r.message.find("reconnect attempt " + std::to_string(failed_attempts) + " failed"),
                std::string::npos)
          << r.message;
    }
  }
  EXPECT_EQ(failed_attempts, 2);

  rig.driver->plugged = true;
  for (int i = 0; i < 20 && !rig.camera->streaming(); ++i) (void)rig.camera->read(frame, 30 * kNsPerMs);
  ASSERT_TRUE(rig.camera->streaming());
  ASSERT_TRUE(rig.driver->produce(bytes, platform::now_ns()));
  ASSERT_EQ(rig.camera->read(frame, 100 * kNsPerMs).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 1u);  // numbering goes on across the reconnect
  EXPECT_EQ(rig.camera->counters().disconnects, 1u);
  EXPECT_EQ(rig.camera->counters().reconnects, 1u);
}

TEST(V4l2, AHungCameraIsReopened) {
  V4l2Options options = small(camera::SourceFormat::kGray8, PixelFormat::kGray8);
  options.live.stall_timeout_ns = 80 * kNsPerMs;
  Rig rig = open_rig(options);
  ASSERT_TRUE(rig.camera);
  Frame frame;
  ReadResult r;
  const auto deadline = platform::now_ns() + 1000 * kNsPerMs;
  do {
    r = rig.camera->read(frame, 30 * kNsPerMs);
  } while (r.status == ReadStatus::kTimeout && platform::now_ns() < deadline);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("no frame for 80 ms"), std::string::npos) << r.message;
  for (int i = 0; i < 20 && !rig.camera->streaming(); ++i) (void)rig.camera->read(frame, 30 * kNsPerMs);
  EXPECT_TRUE(rig.camera->streaming());
  EXPECT_EQ(rig.camera->counters().reconnects, 1u);
  EXPECT_EQ(std::count(rig.driver->calls.begin(), rig.driver->calls.end(), "STREAMOFF"), 1);
}

TEST(V4l2, LoadsOptionsAndNamesBadKeys) {
  auto config = platform::Config::parse(R"([camera]
kind = "v4l2"
device = "/dev/video2"
pixel_format = "grey"
width = 1280
height = 800
fps = 20
buffers = 6
exposure_us = 4000
output = "gray8"
stall_timeout_ms = 500
)",
                                        "rig.toml");
  ASSERT_TRUE(config) << config.message();
  V4l2Options options;
  const auto status = load_options(*config->root().table("camera"), options);
  ASSERT_TRUE(status) << status.message();
  EXPECT_EQ(options.device, "/dev/video2");
  EXPECT_EQ(options.pixel_format, camera::SourceFormat::kGray8);
  EXPECT_EQ(options.width, 1280);
  EXPECT_EQ(options.buffers, 6);
  EXPECT_EQ(options.exposure_us, 4000);
  EXPECT_FALSE(options.gain);
  EXPECT_EQ(options.live.output, PixelFormat::kGray8);
  EXPECT_EQ(options.live.stall_timeout_ns, 500 * kNsPerMs);

  for (const auto& [text, expected] : std::vector<std::pair<std::string, std::string>>{
           {"[camera]\nbuffers = 2\n", "rig.toml:2: key 'camera.buffers': expected 4..32"},
           {"[camera]\npixel_format = \"h264\"\n", "rig.toml:2: key 'camera.pixel_format'"},
           {"[camera]\noutput = \"rgb\"\n", "rig.toml:2: key 'camera.output'"},
           {"[camera]\nexposure = 5\n", "rig.toml:2: unknown key 'camera.exposure'"}}) {
    auto bad = platform::Config::parse(text, "rig.toml");
    ASSERT_TRUE(bad) << bad.message();
    V4l2Options ignored;
    const auto s = load_options(*bad->root().table("camera"), ignored);
    ASSERT_FALSE(s) << text;
    EXPECT_NE(s.message().find(expected), std::string::npos) << s.message();
  }
}

TEST(V4l2, RealDevice) {
  std::string device;
  for (int i = 0; i < 10 && device.empty(); ++i) {
    const std::string path = "/dev/video" + std::to_string(i);
    if (std::filesystem::exists(path)) device = path;
  }
  if (device.empty()) GTEST_SKIP() << "no /dev/video* device on this machine";
  V4l2Options options;
  options.device = device;
  auto camera = V4l2Camera::open(options, system_kernel());
  if (!camera) GTEST_SKIP() << device << " does not stream 640x480 YUYV: " << camera.message();
  Frame frame;
  ReadResult r;
  for (int i = 0; i < 30 && r.status != ReadStatus::kOk; ++i) r = (*camera)->read(frame, 200 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kOk) << r.message;
  EXPECT_LE(frame.t_sensor_ns, frame.t_capture_ns);
  EXPECT_GT(frame.t_sensor_ns, frame.t_capture_ns - platform::kNsPerSecond);
}

}  // namespace
}  // namespace retrace::drivers::v4l2
