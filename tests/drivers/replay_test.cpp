// Replay devices end to end: the clock's pacing (checked on a fake clock, never on wall time), the
// camera's frames in order with an explicit end of stream and skippable errors, the candump bus,
// the devices of a whole recording on threads, and the `retrace replay` command.
#include <filesystem>
#include <mutex>
#include <thread>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "drivers/camera/replay/replay_camera.h"
#include "drivers/can/candump/candump.h"
#include "drivers/can/candump/candump_bus.h"
#include "drivers/can/odometry/odometry.h"
#include "drivers/replay/replay_clock.h"
#include "drivers/replay/replay_devices.h"
#include "tests/drivers/recording_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::drivers {
namespace {

namespace fs = std::filesystem;
using platform::kNsPerMs;
using platform::kNsPerSecond;
using platform::TimeNs;
using recording::Recording;

// A clock that jumps to each deadline instead of sleeping, and remembers the deadlines.
class FakeClock final : public ClockSource {
 public:
  explicit FakeClock(TimeNs start) : now_(start) {}
  TimeNs now_ns() override {
    std::lock_guard lock(mutex_);
    return now_;
  }
  void sleep_until_ns(TimeNs deadline) override {
    std::lock_guard lock(mutex_);
    sleeps_.push_back(deadline);
    now_ = std::max(now_, deadline);
  }
  std::vector<TimeNs> sleeps() {
    std::lock_guard lock(mutex_);
    return sleeps_;
  }

 private:
  std::mutex mutex_;
  TimeNs now_;
  std::vector<TimeNs> sleeps_;
};

TEST(ReplayClock, FastModeNeverWaits) {
  FakeClock fake(1000);
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0, fake);
  EXPECT_TRUE(clock.wait_until(1'000 * kNsPerSecond, 0));
  EXPECT_TRUE(fake.sleeps().empty());
}

TEST(ReplayClock, PacedModeMapsRecordingTimeToWallTime) {
  FakeClock fake(1000);
  ReplayClock clock(ReplayClock::Mode::kRecordedPace, 5 * kNsPerSecond, fake);
  clock.start();
  EXPECT_EQ(clock.due_ns(5 * kNsPerSecond), 1000);
  EXPECT_TRUE(clock.wait_until(5 * kNsPerSecond, 0)) << "due at once";
  EXPECT_TRUE(clock.wait_until(5 * kNsPerSecond + 300, -1));
  EXPECT_EQ(fake.sleeps(), std::vector<TimeNs>{1300});
  // Due in 1 s, but only 100 ms allowed: sleeps the 100 ms and reports not yet due.
  EXPECT_FALSE(clock.wait_until(6 * kNsPerSecond, 100 * kNsPerMs));
  EXPECT_EQ(fake.sleeps().back(), 1300 + 100 * kNsPerMs);
  EXPECT_TRUE(clock.wait_until(6 * kNsPerSecond, 2 * kNsPerSecond));
  EXPECT_EQ(fake.sleeps().back(), 1000 + kNsPerSecond);
}

class ReplayTest : public ::testing::Test {
 protected:
  ReplayTest() : scratch_("replay") {}
  void SetUp() override {
    ASSERT_TRUE(retrace::testing::write_tiny_recording(dir()));
    auto opened = Recording::open(dir());
    ASSERT_TRUE(opened) << opened.message();
    recording_ = std::make_unique<Recording>(std::move(opened).value());
  }
  std::string dir() const { return scratch_.file("rec"); }

  retrace::testing::ScratchDir scratch_;
  std::unique_ptr<Recording> recording_;
};

TEST_F(ReplayTest, CameraDeliversFramesInOrderThenEndOfStream) {
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0);
  replay::ReplayCamera camera(*recording_, 1, clock);
  EXPECT_EQ(camera.name(), "right");
  EXPECT_EQ(camera.width(), 32);
  EXPECT_EQ(camera.height(), 24);
  EXPECT_EQ(camera.frame_count(), 5u);
  Frame frame;
  for (int i = 0; i < 5; ++i) {
    const ReadResult result = camera.read(frame, 0);
    ASSERT_EQ(result.status, ReadStatus::kOk) << result.message;
    EXPECT_EQ(frame.sequence, static_cast<std::uint64_t>(i));
    EXPECT_EQ(frame.camera, 1);
    EXPECT_EQ(frame.t_sensor_ns, kNsPerSecond + i * 100 * kNsPerMs + kNsPerMs);
    EXPECT_EQ(frame.format, PixelFormat::kBgr8);
    ASSERT_TRUE(frame.buffer);
    EXPECT_EQ(frame.buffer.size(), 32u * 24u * 3u);
    EXPECT_EQ(frame.image().at<cv::Vec3b>(23, 31)[2], retrace::testing::tiny_pixel(1, i));
  }
  EXPECT_EQ(camera.read(frame, 0).status, ReadStatus::kEndOfStream);
  EXPECT_EQ(camera.read(frame, 0).status, ReadStatus::kEndOfStream) << "stays at the end";
  EXPECT_FALSE(frame.buffer) << "the last buffer went back to the pool";
  EXPECT_EQ(camera.pool().available(), camera.pool().count());
}

TEST_F(ReplayTest, GrayFramesDecodeIntoThePool) {
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0);
  replay::ReplayCameraOptions options;
  options.format = PixelFormat::kGray8;
  replay::ReplayCamera camera(*recording_, 0, clock, options);
  Frame frame;
  ASSERT_EQ(camera.read(frame, 0).status, ReadStatus::kOk);
  EXPECT_EQ(frame.buffer.size(), 32u * 24u);
  EXPECT_EQ(frame.image().at<std::uint8_t>(0, 0), retrace::testing::tiny_pixel(0, 0));
}

TEST_F(ReplayTest, PacedCameraWaitsForEachRecordedTime) {
  FakeClock fake(50 * kNsPerSecond);
  // The origin is the recording's first timestamp (the first CAN frame, 0.9 s).
  ReplayClock clock(ReplayClock::Mode::kRecordedPace, replay::ReplayDevices::origin_of(*recording_), fake);
  EXPECT_EQ(clock.origin_ns(), 900 * kNsPerMs);
  clock.start();
  replay::ReplayCamera camera(*recording_, 0, clock);
  Frame frame;
  while (camera.read(frame, -1).status == ReadStatus::kOk) {
  }
  std::vector<TimeNs> expected;
  for (int i = 0; i < 5; ++i) expected.push_back(50 * kNsPerSecond + 100 * kNsPerMs + i * 100 * kNsPerMs);
  EXPECT_EQ(fake.sleeps(), expected);
}

TEST_F(ReplayTest, PacedReadTimesOutBeforeTheFrameIsDue) {
  FakeClock fake(0);
  ReplayClock clock(ReplayClock::Mode::kRecordedPace, 0, fake);
  replay::ReplayCamera camera(*recording_, 0, clock);
  Frame frame;
  EXPECT_EQ(camera.read(frame, 10 * kNsPerMs).status, ReadStatus::kTimeout);
  EXPECT_EQ(camera.position(), 0u) << "a timeout consumes nothing";
  EXPECT_EQ(camera.read(frame, -1).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 0u);
}

TEST_F(ReplayTest, CorruptImageIsAnErrorNamingTheFileThenSkipped) {
  retrace::testing::write_text(fs::path(dir()) / "left/000001.png", "this is not a PNG");
  cv::imwrite((fs::path(dir()) / "left/000003.png").string(), cv::Mat(16, 16, CV_8UC3, cv::Scalar::all(3)));
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0);
  replay::ReplayCamera camera(*recording_, 0, clock);
  Frame frame;
  ASSERT_EQ(camera.read(frame, 0).status, ReadStatus::kOk);
  const ReadResult corrupt = camera.read(frame, 0);
  ASSERT_EQ(corrupt.status, ReadStatus::kError);
  EXPECT_NE(corrupt.message.find("left/000001.png (frames.csv:4)"), std::string::npos) << corrupt.message;
  ASSERT_EQ(camera.read(frame, 0).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 2u) << "the skipped frame leaves a gap";
  const ReadResult wrong_size = camera.read(frame, 0);
  ASSERT_EQ(wrong_size.status, ReadStatus::kError);
  EXPECT_NE(wrong_size.message.find("left/000003.png"), std::string::npos) << wrong_size.message;
  EXPECT_NE(wrong_size.message.find("16x16"), std::string::npos) << wrong_size.message;
  ASSERT_EQ(camera.read(frame, 0).status, ReadStatus::kOk);
  EXPECT_EQ(frame.sequence, 4u);
  EXPECT_EQ(camera.read(frame, 0).status, ReadStatus::kEndOfStream);
}

TEST_F(ReplayTest, ExhaustedPoolIsBackpressureNotLoss) {
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0);
  replay::ReplayCameraOptions options;
  options.pool_buffers = 1;
  replay::ReplayCamera camera(*recording_, 0, clock, options);
  Frame held;
  Frame next;
  ASSERT_EQ(camera.read(held, 0).status, ReadStatus::kOk);
  EXPECT_EQ(camera.read(next, 2 * kNsPerMs).status, ReadStatus::kTimeout);
  held.buffer.release();
  ASSERT_EQ(camera.read(next, 0).status, ReadStatus::kOk);
  EXPECT_EQ(next.sequence, 1u) << "nothing was dropped while the pool was empty";
}

TEST_F(ReplayTest, AtRecordedPaceAFrameWithNoFreeBufferIsLostAsInALiveDriver) {
  FakeClock fake(0);
  ReplayClock clock(ReplayClock::Mode::kRecordedPace, 0, fake);
  clock.start();
  replay::ReplayCameraOptions options;
  options.pool_buffers = 2;
  options.drop_when_no_buffer = true;
  replay::ReplayCamera camera(*recording_, 0, clock, options);
  Frame a, b, c;
  ASSERT_EQ(camera.read(a, -1).status, ReadStatus::kOk);
  ASSERT_EQ(camera.read(b, -1).status, ReadStatus::kOk);
  a.buffer.release();  // the consumer kept up: frame 2 finds a buffer
  ASSERT_EQ(camera.read(c, -1).status, ReadStatus::kOk);
  EXPECT_EQ(c.sequence, 2u);
  EXPECT_EQ(camera.dropped(), 0u);
  // b and c still held when frames 3 and 4 come: both are lost, and the stream ends.
  EXPECT_EQ(camera.read(a, -1).status, ReadStatus::kEndOfStream);
  EXPECT_EQ(camera.dropped(), 2u);
}

TEST_F(ReplayTest, DevicesDropOnlyAtRecordedPace) {
  for (const auto mode : {ReplayClock::Mode::kRecordedPace, ReplayClock::Mode::kAsFastAsPossible}) {
    FakeClock fake(0);
    replay::ReplayOptions options;
    options.mode = mode;
    options.camera.pool_buffers = 1;
    replay::ReplayDevices devices(*recording_, options, fake);
    devices.clock().start();
    auto& camera = *devices.cameras().front();
    Frame held, next;
    ASSERT_EQ(camera.read(held, -1).status, ReadStatus::kOk);
    const bool paced = mode == ReplayClock::Mode::kRecordedPace;
    // Paced, the fake clock jumps to each frame's time; as fast as possible, the pool wait is real.
    const auto status = camera.read(next, paced ? -1 : 2 * kNsPerMs);
    if (paced) {
      EXPECT_EQ(status.status, ReadStatus::kEndOfStream);
      EXPECT_EQ(camera.dropped(), 4u);
    } else {
      EXPECT_EQ(status.status, ReadStatus::kTimeout) << "as fast as possible waits: backpressure";
      EXPECT_EQ(camera.dropped(), 0u);
    }
  }
}

TEST_F(ReplayTest, CandumpBusReplaysOneInterface) {
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0);
  auto bus = candump::CandumpBus::from_recording(*recording_, "can0", clock);
  EXPECT_NE(bus->name().find("can.log#can0"), std::string::npos);
  CanFrame frame;
  std::vector<CanFrame> frames;
  while (bus->read(frame, 0).status == ReadStatus::kOk) frames.push_back(frame);
  EXPECT_EQ(frames, recording_->can_frames());
  EXPECT_EQ(bus->read(frame, 0).status, ReadStatus::kEndOfStream);

  auto other = candump::CandumpBus::from_recording(*recording_, "can1", clock);
  EXPECT_EQ(other->read(frame, 0).status, ReadStatus::kEndOfStream);
}

TEST_F(ReplayTest, CandumpBusFromLogFileFiltersInterface) {
  const std::string path = scratch_.file("mixed.log");
  retrace::testing::write_text(path,
                               "(1.000000) can0 123#01\n(1.000001) can1 456#02\n(1.000002) can0 124#03\n");
  ReplayClock clock(ReplayClock::Mode::kAsFastAsPossible, 0);
  auto bus = candump::CandumpBus::open_log(path, "can0", clock);
  ASSERT_TRUE(bus) << bus.message();
  EXPECT_EQ((*bus)->size(), 2u);
  auto all = candump::CandumpBus::open_log(path, "", clock);
  ASSERT_TRUE(all);
  EXPECT_EQ((*all)->size(), 3u);
  retrace::testing::write_text(path, "(1.000000) can0 123#01\nbroken\n");
  auto broken = candump::CandumpBus::open_log(path, "", clock);
  ASSERT_FALSE(broken);
  EXPECT_NE(broken.message().find("mixed.log:2:"), std::string::npos) << broken.message();
}

TEST_F(ReplayTest, DevicesOnThreadsDeliverEverythingAndOdometry) {
  replay::ReplayOptions options;
  options.mode = ReplayClock::Mode::kAsFastAsPossible;
  replay::ReplayDevices devices(*recording_, options);
  ASSERT_EQ(devices.cameras().size(), 2u);
  ASSERT_EQ(devices.buses().size(), 1u);
  EXPECT_EQ(devices.buses()[0].interface, "can0");

  std::vector<std::vector<TimeNs>> times(2);
  auto decoder = odometry::OdometryDecoder::create(recording_->info().can_signals);
  ASSERT_TRUE(decoder);
  {
    std::vector<std::jthread> threads;
    for (std::size_t i = 0; i < 2; ++i) {
      threads.emplace_back([&, i] {
        Frame frame;
        while (devices.cameras()[i]->read(frame, 100 * kNsPerMs).status == ReadStatus::kOk) {
          times[i].push_back(frame.t_sensor_ns);
        }
      });
    }
    threads.emplace_back([&] {
      CanFrame frame;
      while (devices.buses()[0].bus->read(frame, 100 * kNsPerMs).status == ReadStatus::kOk) {
        decoder->add(frame, devices.buses()[0].interface);
      }
    });
  }
  for (std::size_t i = 0; i < 2; ++i) {
    ASSERT_EQ(times[i].size(), 5u);
    EXPECT_TRUE(std::is_sorted(times[i].begin(), times[i].end()));
  }
  EXPECT_EQ(decoder->counters().speed_frames, 13u);
  EXPECT_EQ(decoder->counters().yaw_frames, 13u);
  // 2 m/s from 0.9 s to 1.5 s.
  EXPECT_NEAR(decoder->total_distance_m(), 1.2, 1e-3);
  EXPECT_NEAR(*decoder->distance_at(times[0][2]), 0.6, 1e-3);
}

TEST_F(ReplayTest, PassesPlayTheRecordingAgainLaterInTime) {
  replay::ReplayOptions options;
  options.mode = ReplayClock::Mode::kAsFastAsPossible;
  options.passes = 2;
  replay::ReplayDevices devices(*recording_, options);
  const TimeNs period = devices.passes().period_ns;
  // The tiny recording spans 0.9 s .. 1.5 s (CAN) with frames every 100 ms: one pass is the span
  // plus one frame interval.
  EXPECT_EQ(period, replay::ReplayDevices::pass_period_of(*recording_));
  EXPECT_GT(period, 600 * kNsPerMs);

  auto& camera = *devices.cameras()[0];
  Frame frame;
  std::vector<TimeNs> times;
  std::vector<std::uint64_t> sequences;
  while (camera.read(frame, 0).status == ReadStatus::kOk) {
    times.push_back(frame.t_sensor_ns);
    sequences.push_back(frame.sequence);
  }
  ASSERT_EQ(times.size(), 10U);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(times[i + 5], times[i] + period) << i;
    EXPECT_EQ(sequences[i + 5], sequences[i] + 5) << "sequence numbers continue: " << i;
  }
  EXPECT_GT(times[5], times[4]);
  EXPECT_EQ(devices.passes().in_first_pass(times[7], devices.clock().origin_ns()), times[2]);

  auto decoder = odometry::OdometryDecoder::create(recording_->info().can_signals);
  ASSERT_TRUE(decoder);
  CanFrame can;
  TimeNs last_can = INT64_MIN;
  std::size_t can_frames = 0;
  while (devices.buses()[0].bus->read(can, 0).status == ReadStatus::kOk) {
    EXPECT_GE(can.t_ns, last_can) << "CAN time never goes back, also across passes";
    last_can = can.t_ns;
    ++can_frames;
    decoder->add(can, "can0");
  }
  EXPECT_EQ(can_frames, 2 * recording_->can_frames().size());
  // Distance keeps growing: both passes' 1.2 m (and the seam between them at the same speed).
  EXPECT_GE(decoder->total_distance_m(), 2.4 - 1e-3);
}

TEST_F(ReplayTest, ReplayCommandPrintsSummary) {
  const std::string binary = retrace::testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN is not set (run through ctest)";
  std::string output;
  ASSERT_EQ(retrace::testing::run_command(binary + " replay --fast " + dir(), &output), 0) << output;
  EXPECT_NE(output.find("camera left: 5 frames, 0 errors skipped"), std::string::npos) << output;
  EXPECT_NE(output.find("camera right: 5 frames"), std::string::npos) << output;
  EXPECT_NE(output.find("CAN frames: 26"), std::string::npos) << output;
  EXPECT_NE(output.find("travelled distance: 1.200 m"), std::string::npos) << output;
  EXPECT_NE(output.find("duration: 0.600 s"), std::string::npos) << output;

  fs::remove(fs::path(dir()) / "right/000004.png");
  output.clear();
  EXPECT_EQ(retrace::testing::run_command(binary + " replay " + dir(), &output), 1);
  EXPECT_NE(output.find("frames.csv:11: field 'file'"), std::string::npos) << output;
}

}  // namespace
}  // namespace retrace::drivers
