// AravisCamera against Aravis' own fake camera, in-process ("Fake_1": real Aravis buffers through
// the Aravis stream machinery) with the frames of the FOREST_SMALL recording fed through its fill-
// pattern callback, and over the GigE Vision protocol to arv-fake-gv-camera-0.8 on loopback.
#include <csignal>
#include <cstring>
#include <filesystem>

#include <arv.h>
#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>
#include <spawn.h>
#include <sys/wait.h>

#include "drivers/camera/aravis/aravis_camera.h"
#include "tests/drivers/vehicle/aravis_feed.h"
#include "drivers/recording/recording.h"
#include "tests/support/test_support.h"

extern char** environ;

namespace retrace::drivers::aravis {
namespace {

using platform::kNsPerMs;

class AravisFake : public ::testing::Test {
 protected:
  void SetUp() override {
    const std::string dir = testing::forest_small_dir();
    if (!std::filesystem::exists(dir + "/recording.yaml"))
      GTEST_SKIP() << "no FOREST_SMALL recording at " << dir;
    auto recording = recording::Recording::open(dir);
    ASSERT_TRUE(recording) << recording.message();
    for (const auto& entry : recording->frames()) {
      if (entry.camera != 0) continue;
      auto image = recording->load_image(entry);
      ASSERT_TRUE(image) << image.message();
      cv::Mat grey;
      cv::cvtColor(*image, grey, cv::COLOR_BGR2GRAY);
      feed_.images.push_back(grey);
      if (feed_.images.size() == 6) break;
    }
    ASSERT_FALSE(feed_.images.empty());
    enable_fake_interface();
  }

  AravisOptions options() {
    AravisOptions o;
    o.camera = "Fake_1";
    o.pixel_format = "Mono8";
    o.width = feed_.images[0].cols;
    o.height = feed_.images[0].rows;
    o.fps = 50;
    o.live.output = PixelFormat::kGray8;
    o.live.reconnect.initial_ns = 5 * kNsPerMs;
    o.live.reconnect.max_ns = 20 * kNsPerMs;
    o.on_open = [this](ArvCamera* camera) { testing::feed_fake_camera(camera, &feed_); };
    return o;
  }

  // Index of the recording image `frame` shows exactly, or -1.
  int match(Frame& frame) const {
    for (std::size_t i = 0; i < feed_.images.size(); ++i) {
      if (cv::norm(frame.image(), feed_.images[i], cv::NORM_INF) == 0.0) return static_cast<int>(i);
    }
    return -1;
  }

  static ReadResult read_next(AravisCamera& camera, Frame& frame) {
    ReadResult r;
    for (int i = 0; i < 40; ++i) {
      r = camera.read(frame, 100 * kNsPerMs);
      if (r.status != ReadStatus::kTimeout) break;
    }
    return r;
  }

  // The first frames of the recording's left camera, greyscale, as the fake sensor's images.
  testing::AravisFeed feed_;
};

TEST_F(AravisFake, RecordingFramesArriveIntactThroughTheStream) {
  auto camera = AravisCamera::open(options());
  ASSERT_TRUE(camera) << camera.message();
  EXPECT_EQ((*camera)->width(), feed_.images[0].cols);
  EXPECT_EQ((*camera)->height(), feed_.images[0].rows);
  int previous = -1;
  std::uint64_t previous_sequence = 0;
  for (int n = 0; n < 8; ++n) {
    Frame frame;
    const ReadResult r = read_next(**camera, frame);
    ASSERT_EQ(r.status, ReadStatus::kOk) << r.message;
    const int index = match(frame);
    ASSERT_GE(index, 0) << "frame " << frame.sequence << " is none of the recording's images";
    if (previous >= 0 && frame.sequence == previous_sequence + 1) {
      EXPECT_EQ(index, (previous + 1) % static_cast<int>(feed_.images.size()));
    }
    EXPECT_LE(frame.t_sensor_ns, frame.t_capture_ns);
    previous = index;
    previous_sequence = frame.sequence;
  }
  EXPECT_EQ((*camera)->counters().corrupt, 0u);
}

TEST_F(AravisFake, GreyFramesBecomeBgr) {
  AravisOptions o = options();
  o.live.output = PixelFormat::kBgr8;
  auto camera = AravisCamera::open(o);
  ASSERT_TRUE(camera) << camera.message();
  Frame frame;
  ASSERT_EQ(read_next(**camera, frame).status, ReadStatus::kOk);
  std::vector<cv::Mat> channels;
  cv::split(frame.image(), channels);
  bool any = false;
  for (const auto& image : feed_.images) any = any || cv::norm(channels[1], image, cv::NORM_INF) == 0.0;
  EXPECT_TRUE(any);
  EXPECT_EQ(cv::norm(channels[0], channels[2], cv::NORM_INF), 0.0);
}

TEST_F(AravisFake, LostControlIsReportedAndTheCameraReopened) {
  auto camera = AravisCamera::open(options());
  ASSERT_TRUE(camera) << camera.message();
  Frame frame;
  ASSERT_EQ(read_next(**camera, frame).status, ReadStatus::kOk);
  (*camera)->mark_control_lost();
  const ReadResult r = (*camera)->read(frame, 100 * kNsPerMs);
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("control connection was lost; reconnecting"), std::string::npos) << r.message;
  EXPECT_FALSE((*camera)->streaming());
  ASSERT_EQ(read_next(**camera, frame).status, ReadStatus::kOk);
  EXPECT_GE(match(frame), 0);  // the fill pattern is installed again on the new device
  EXPECT_EQ((*camera)->counters().reconnects, 1u);
}

TEST_F(AravisFake, AStalledCameraIsReopened) {
  AravisOptions o = options();
  o.fps = 1;  // one frame a second, against a 150 ms stall timeout
  o.live.stall_timeout_ns = 150 * kNsPerMs;
  auto camera = AravisCamera::open(o);
  ASSERT_TRUE(camera) << camera.message();
  Frame frame;
  ReadResult r;
  for (int i = 0; i < 20; ++i) {
    r = (*camera)->read(frame, 50 * kNsPerMs);
    if (r.status == ReadStatus::kError) break;
  }
  ASSERT_EQ(r.status, ReadStatus::kError);
  EXPECT_NE(r.message.find("no frame for 150 ms"), std::string::npos) << r.message;
  EXPECT_GE((*camera)->counters().disconnects, 1u);
}

TEST_F(AravisFake, APixelFormatTheCameraLacksIsAnErrorNamingTheFeature) {
  AravisOptions o = options();
  o.pixel_format = "BGR8";  // the fake offers Mono8, Mono16, RGB8 and Bayer formats
  auto camera = AravisCamera::open(o);
  ASSERT_FALSE(camera);
  EXPECT_NE(camera.message().find("aravis:Fake_1: setting PixelFormat"), std::string::npos)
      << camera.message();
}

TEST(AravisOptions, LoadsAndNamesBadKeys) {
  auto config = platform::Config::parse(R"([camera]
kind = "aravis"
serial = "21234567"
pixel_format = "BGR8"
width = 1920
height = 1200
fps = 10
exposure_us = 2500
packet_resend = false
packet_socket = false
socket_buffer_bytes = 4194304
)",
                                        "rig.toml");
  ASSERT_TRUE(config) << config.message();
  AravisOptions options;
  const auto status = load_options(*config->root().table("camera"), options);
  ASSERT_TRUE(status) << status.message();
  EXPECT_EQ(options.serial, "21234567");
  EXPECT_EQ(options.width, 1920);
  EXPECT_EQ(options.fps, 10.0);
  EXPECT_FALSE(options.packet_resend);
  EXPECT_FALSE(options.packet_socket);
  EXPECT_EQ(options.socket_buffer_bytes, 4194304);
  auto bad = platform::Config::parse("[camera]\npixel_format = \"YUV422\"\n", "rig.toml");
  ASSERT_TRUE(bad);
  AravisOptions ignored;
  const auto s = load_options(*bad->root().table("camera"), ignored);
  ASSERT_FALSE(s);
  EXPECT_NE(s.message().find("rig.toml:2: key 'camera.pixel_format'"), std::string::npos) << s.message();
}

// arv-fake-gv-camera-0.8 serves GVCP/GVSP on 127.0.0.1; the driver opens it by address, which
// exercises discovery, GenICam download, packet size negotiation and the GVSP receiver: through
// Aravis' packet socket where it can open one (as root) and through a UDP socket.
void stream_from_the_fake_gv_camera(bool packet_socket) {
  const char* server = "/usr/bin/arv-fake-gv-camera-0.8";
  if (!std::filesystem::exists(server))
    GTEST_SKIP() << server << " is not installed (apt-get install aravis-tools)";
  pid_t pid = 0;
  char arg0[] = "arv-fake-gv-camera-0.8";
  char arg1[] = "-i";
  char arg2[] = "127.0.0.1";
  char arg3[] = "-s";
  char arg4[] = "RTR0001";
  char* argv[] = {arg0, arg1, arg2, arg3, arg4, nullptr};
  ASSERT_EQ(posix_spawn(&pid, server, nullptr, nullptr, argv, environ), 0);
  struct Reaper {
    pid_t pid;
    ~Reaper() {
      ::kill(pid, SIGTERM);
      ::waitpid(pid, nullptr, 0);
    }
  } reaper{pid};
  AravisOptions options;
  options.camera = "127.0.0.1";
  options.pixel_format = "Mono8";
  options.width = 320;
  options.height = 240;
  options.fps = 25;
  options.packet_resend = true;
  options.packet_socket = packet_socket;
  options.socket_buffer_bytes = 1 << 20;
  options.live.output = PixelFormat::kGray8;
  platform::Result<std::unique_ptr<AravisCamera>> camera = platform::make_error("not tried");
  for (int attempt = 0; attempt < 20 && !camera; ++attempt) {
    platform::sleep_until_ns(platform::now_ns() + 100 * kNsPerMs);  // the server needs a moment to listen
    camera = AravisCamera::open(options);
  }
  if (!camera) GTEST_SKIP() << "cannot reach the fake GigE Vision camera on loopback: " << camera.message();
  int frames = 0;
  for (int i = 0; i < 100 && frames < 5; ++i) {
    Frame frame;
    const ReadResult r = (*camera)->read(frame, 200 * kNsPerMs);
    if (r.status == ReadStatus::kOk) {
      ++frames;
      EXPECT_EQ(frame.width, 320);
      // The fake GV camera draws a moving diagonal gradient: not a blank image.
      double lo = 0, hi = 0;
      cv::minMaxLoc(frame.image(), &lo, &hi);
      EXPECT_GT(hi, lo);
    }
  }
  EXPECT_EQ(frames, 5) << "corrupt: " << (*camera)->counters().corrupt;
}

TEST(AravisGigE, StreamsFromTheFakeGvCameraOnLoopback) { stream_from_the_fake_gv_camera(true); }

TEST(AravisGigE, StreamsFromTheFakeGvCameraThroughAUdpSocket) { stream_from_the_fake_gv_camera(false); }

}  // namespace
}  // namespace retrace::drivers::aravis
