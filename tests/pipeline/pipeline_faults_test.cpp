// The device faults of a live run (issue 6, item 7), injected through fakes behind the Camera and
// CanBus interfaces, the pipeline run stepped so the test is deterministic:
//   * a camera that stops delivering (unplugged, hung: the driver reports errors while it
//     reconnects with backoff) -> the run goes on, the gap is marked by "device" events;
//   * CAN silence -> frames in it have no odometry, are counted and never keyframes; keyframes
//     resume with the signal;
//   * corrupt frames are counted (pipeline_run_test: ACorruptKeyframeImageIsCountedAndSkipped).
// The drivers' own reconnect and timeout handling is tested per driver (tests/drivers/vehicle).
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "drivers/can/odometry/j1939.h"
#include "drivers/can/odometry/signals.h"
#include "pipeline/pipeline.h"
#include "tests/pipeline/pipeline_fixture.h"

namespace retrace::pipeline {
namespace {

using platform::kNsPerMs;
using platform::TimeNs;

constexpr TimeNs kFramePeriod = 100 * kNsPerMs;

// Frames every 100 ms of sensor time; reads [gap_from, gap_to) fail as a driver reports an
// unplugged camera while it reconnects.
class FlakyCamera final : public drivers::Camera {
 public:
  // `lose_every` > 0: every lose_every-th frame is lost in the driver (no buffer free), which shows
  // only as a gap in the sequence.
  FlakyCamera(int frames, int gap_from, int gap_to, int lose_every = 0)
      : frames_(frames), gap_from_(gap_from), gap_to_(gap_to), lose_every_(lose_every), pool_(4, 64 * 64 * 3) {}
  std::string name() const override { return "fake:flaky"; }
  int width() const override { return 64; }
  int height() const override { return 64; }
  drivers::PixelFormat format() const override { return drivers::PixelFormat::kBgr8; }
  drivers::ReadResult read(drivers::Frame& frame, TimeNs) override {
    frame.buffer = {};
    if (next_ >= frames_) return {drivers::ReadStatus::kEndOfStream, {}};
    int i = next_++;
    if (lose_every_ > 0 && i % lose_every_ == lose_every_ - 1) {
      if (next_ >= frames_) return {drivers::ReadStatus::kEndOfStream, {}};
      i = next_++;
    }
    if (i >= gap_from_ && i < gap_to_) {
      return {drivers::ReadStatus::kError, "fake:flaky: device gone (ENODEV); reconnecting"};
    }
    frame.buffer = pool_.acquire();
    if (!frame.buffer) {  // threaded: every buffer is still downstream; this frame comes at the next read
      next_ = i;
      return {drivers::ReadStatus::kTimeout, {}};
    }
    frame.sequence = static_cast<std::uint64_t>(i);
    frame.t_sensor_ns = frame.t_capture_ns = i * kFramePeriod;
    frame.width = frame.height = 64;
    frame.format = drivers::PixelFormat::kBgr8;
    // Different content per frame, so the encoder sees real variety.
    for (std::size_t p = 0; p < 64 * 64 * 3; ++p) frame.buffer.data()[p] = static_cast<std::uint8_t>(p * (i + 1));
    return {};
  }

 private:
  int frames_, gap_from_, gap_to_, lose_every_;
  int next_ = 0;
  platform::BufferPool pool_;
};

// CCVS wheel speed every 20 ms at 2 m/s, silent in [silence_from, silence_to).
class SilentBus final : public drivers::CanBus {
 public:
  SilentBus(TimeNs end, TimeNs silence_from, TimeNs silence_to)
      : end_(end), silence_from_(silence_from), silence_to_(silence_to) {}
  std::string name() const override { return "fake:can0"; }
  drivers::ReadResult read(drivers::CanFrame& frame, TimeNs) override {
    if (t_ >= silence_from_ && t_ < silence_to_) t_ = silence_to_;
    if (t_ > end_) return {drivers::ReadStatus::kEndOfStream, {}};
    frame = drivers::j1939::encode_ccvs(t_, 2.0, 0);
    t_ += 20 * kNsPerMs;
    return {};
  }

 private:
  TimeNs end_, silence_from_, silence_to_;
  TimeNs t_ = 0;
};

// A bus at line rate: the CCVS wheel speed every 20 ms as SilentBus sends it, and between two of
// them `others` frames of everything else a vehicle bus carries (1 Mbit/s of 8-byte extended frames
// is about 8000 a second, so 159 between two speeds), among them what a decoder must not take for
// the speed: the same PGN from another source address, remote and error frames, short and empty
// frames, and standard identifiers that share the low bits of the speed's.
class FloodedBus final : public drivers::CanBus {
 public:
  FloodedBus(TimeNs end, int others) : end_(end), others_(others), sent_others_(others) {}
  std::string name() const override { return "fake:flooded"; }
  drivers::ReadResult read(drivers::CanFrame& frame, TimeNs) override {
    if (t_ > end_) return {drivers::ReadStatus::kEndOfStream, {}};
    if (sent_others_ == others_) {
      frame = drivers::j1939::encode_ccvs(t_, 2.0, 0);
      t_ += 20 * kNsPerMs;
      sent_others_ = 0;
      return {};
    }
    const std::uint32_t n = ++count_;
    frame = drivers::j1939::encode_ccvs(t_ - 20 * kNsPerMs + (sent_others_ + 1) * (20 * kNsPerMs / (others_ + 1)),
                                        40.0, 0);
    switch (n % 6) {
      case 0: frame.id = (frame.id & ~0xFFu) | (1 + n % 250); break;  // the speed's PGN, another sender
      case 1: frame.remote = true; break;
      case 2: frame.error = true; break;
      case 3: frame.length = static_cast<std::uint8_t>(n % 3); break;  // short
      case 4: frame.extended = false; frame.id = frame.id & 0x7FF; break;
      default: {  // anything else, never the speed's PGN
        const std::uint32_t speed_pgn = (frame.id >> 8) & 0x3FFFF;
        frame.id = 0x18000000u | ((n * 2654435761u) & 0xFFFFFF);
        if (((frame.id >> 8) & 0x3FFFF) == speed_pgn) frame.id ^= 0x100;
      }
    }
    ++sent_others_;
    return {};
  }

 private:
  TimeNs end_;
  int others_;
  int sent_others_;  // starts full: the first frame is a speed
  std::uint32_t count_ = 0;
  TimeNs t_ = 0;
};

class PipelineFaults : public ::testing::Test {
 protected:
  RunSummary run(drivers::Camera& camera, drivers::CanBus& bus, drivers::Camera* view = nullptr,
                 RunMode mode = RunMode::kStepped) {
    PipelineOptions options;
    if (view != nullptr) options.cameras = {0, 1};  // a rig: camera 1's frames are further views
    options.models.place = models_.place;
    options.models.engine.kind = "reference";
    options.keyframes.spacing_m = 1.0;
    options.odometry.signals = {drivers::odometry::j1939_ccvs_preset(0)};
    auto pipeline = Pipeline::create(options);
    EXPECT_TRUE(pipeline) << pipeline.message();
    if (!pipeline) return {};
    (*pipeline)->add_sink(std::make_unique<MemorySink>(lines_));
    RunInputs inputs;
    inputs.cameras = {&camera};
    if (view != nullptr) inputs.cameras.push_back(view);
    inputs.buses = {{"can0", &bus}};
    inputs.as_fast_as_possible = true;
    auto summary = (*pipeline)->run(inputs, mode);
    EXPECT_TRUE(summary) << summary.message();
    return summary ? *summary : RunSummary{};
  }
  std::vector<nlohmann::json> events(const std::string& type) const {
    std::vector<nlohmann::json> out;
    for (const auto& line : lines_) {
      auto j = nlohmann::json::parse(line);
      if (j["type"] == type) out.push_back(j);
    }
    return out;
  }

  testing::ScratchDir dir_{"pipeline-faults"};
  Models models_ = write_models(dir_);
  std::vector<std::string> lines_;
};

TEST_F(PipelineFaults, FramesTheCameraLostAreCountedFromSequenceGapsApartFromUnreadableOnes) {
  // Frames 9, 19, ..., 59 lost, reads of 20-22 fail. The gap around 19 is 4 frames, 3 of them the
  // failed reads; frame 59, lost after the last delivered one, shows in no gap.
  FlakyCamera camera(60, 20, 23, 10);
  SilentBus bus(7 * platform::kNsPerSecond, INT64_MAX, INT64_MAX);
  const auto summary = run(camera, bus);
  EXPECT_EQ(summary.camera_dropped, 5U);
  EXPECT_EQ(summary.frame_errors, 3U);
  EXPECT_EQ(summary.frames, 51U);
  const auto stats = events("stats");
  ASSERT_FALSE(stats.empty());
  EXPECT_EQ(stats.back()["camera_dropped"], 5);
}

TEST_F(PipelineFaults, ACameraGapIsMarkedInTheEventsAndTheRunGoesOn) {
  FlakyCamera camera(60, 20, 32);  // 12 failed reads from frame 20 on
  SilentBus bus(7 * platform::kNsPerSecond, INT64_MAX, INT64_MAX);
  const auto summary = run(camera, bus);
  EXPECT_EQ(summary.frames, 48U);
  EXPECT_EQ(summary.frame_errors, 12U);
  EXPECT_EQ(summary.device_gaps, 1U);
  const auto device = events("device");
  ASSERT_EQ(device.size(), 2U);
  EXPECT_EQ(device[0]["status"], "lost");
  EXPECT_EQ(device[0]["device"], "fake:flaky");
  EXPECT_NE(device[0]["message"].get<std::string>().find("ENODEV"), std::string::npos);
  EXPECT_EQ(device[1]["status"], "back");
  EXPECT_EQ(device[1]["errors"], 12);
  // From the last frame before the gap (19) to the first after it (32), on the capture clock.
  EXPECT_NEAR(device[1]["gap_ms"].get<double>(), 13 * 100.0, 1e-6);
  // Keyframes before and after the gap: the run did not stop at it.
  const auto keyframes = events("keyframe");
  ASSERT_FALSE(keyframes.empty());
  EXPECT_LT(keyframes.front()["t_ns"].get<TimeNs>(), 20 * kFramePeriod);
  EXPECT_GE(keyframes.back()["t_ns"].get<TimeNs>(), 32 * kFramePeriod);
}

TEST_F(PipelineFaults, ARigCamerasGapIsMarkedAndCountedAndItsKeyframesGoOnWithoutIt) {
  FlakyCamera camera(60, -1, -1);
  FlakyCamera rear(60, 20, 32);  // the rig's other camera: 12 failed reads from frame 20 on
  SilentBus bus(7 * platform::kNsPerSecond, INT64_MAX, INT64_MAX);
  const auto summary = run(camera, bus, &rear);
  EXPECT_EQ(summary.frames, 60U);
  EXPECT_EQ(summary.frame_errors, 0U) << "the keyframe camera had no fault";
  EXPECT_EQ(summary.device_gaps, 1U);
  ASSERT_EQ(summary.rig_cameras.size(), 1U);
  EXPECT_EQ(summary.rig_cameras[0].camera, 1);
  EXPECT_EQ(summary.rig_cameras[0].frame_errors, 12U);
  EXPECT_GT(summary.rig_cameras[0].keyframes_without, 0U);
  EXPECT_LT(summary.rig_cameras[0].keyframes_without, summary.keyframes);
  const auto device = events("device");
  ASSERT_EQ(device.size(), 2U);
  EXPECT_EQ(device[0]["status"], "lost");
  EXPECT_EQ(device[0]["camera"], 1);
  EXPECT_EQ(device[1]["status"], "back");
  EXPECT_EQ(device[1]["camera"], 1);
  EXPECT_EQ(device[1]["errors"], 12);
  // Keyframes through the gap: the keyframe camera never waited for the other one.
  const auto keyframes = events("keyframe");
  ASSERT_FALSE(keyframes.empty());
  EXPECT_EQ(keyframes.front()["views"], nlohmann::json::array({1}));
  bool during_gap = false;
  for (const auto& k : keyframes) {
    const auto t = k["t_ns"].get<TimeNs>();
    during_gap = during_gap || (t >= 21 * kFramePeriod && t < 31 * kFramePeriod);
  }
  EXPECT_TRUE(during_gap);
}

TEST_F(PipelineFaults, CanSilenceMarksOdometryStaleAndKeyframesResumeAfterIt) {
  FlakyCamera camera(60, -1, -1);
  // No CAN between 2 s and 4 s: with the default 500 ms stale timeout, frames from 2.5 s to 4 s
  // have no odometry.
  SilentBus bus(7 * platform::kNsPerSecond, 2 * platform::kNsPerSecond, 4 * platform::kNsPerSecond);
  const auto summary = run(camera, bus);
  EXPECT_EQ(summary.frames, 60U);
  EXPECT_EQ(summary.frame_errors, 0U);
  EXPECT_GE(summary.odometry_unavailable, 14U);
  EXPECT_LE(summary.odometry_unavailable, 17U);
  bool before = false, after = false;
  for (const auto& k : events("keyframe")) {
    const auto t = k["t_ns"].get<TimeNs>();
    // No keyframe is chosen where odometry was stale.
    EXPECT_FALSE(t > 2'500 * kNsPerMs && t < 4'000 * kNsPerMs) << t;
    before = before || t < 2'000 * kNsPerMs;
    after = after || t > 4'000 * kNsPerMs;
  }
  EXPECT_TRUE(before);
  EXPECT_TRUE(after);
  EXPECT_TRUE(events("device").empty());
}

// The bus flooded at line rate, the pipeline threaded (a CAN thread decoding beside capture): the
// same odometry and the same keyframes as on a bus that carries the wheel speed alone.
TEST_F(PipelineFaults, ACanBusFloodedAtLineRateGivesTheSameOdometryAndKeyframesAsAQuietOne) {
  const TimeNs end = 7 * platform::kNsPerSecond;
  FlakyCamera quiet_camera(60, -1, -1);
  FloodedBus quiet(end, 0);
  const auto baseline = run(quiet_camera, quiet, nullptr, RunMode::kThreaded);
  std::vector<std::pair<TimeNs, double>> expected;
  for (const auto& k : events("keyframe")) expected.emplace_back(k["t_ns"].get<TimeNs>(), k["s_m"].get<double>());
  lines_.clear();
  FlakyCamera camera(60, -1, -1);
  FloodedBus flooded(end, 159);
  const auto summary = run(camera, flooded, nullptr, RunMode::kThreaded);
  std::vector<std::pair<TimeNs, double>> got;
  for (const auto& k : events("keyframe")) got.emplace_back(k["t_ns"].get<TimeNs>(), k["s_m"].get<double>());
  ASSERT_GT(expected.size(), 5u);
  EXPECT_EQ(got, expected);
  EXPECT_EQ(summary.odometry_unavailable, baseline.odometry_unavailable);
  EXPECT_NEAR(summary.distance_m, baseline.distance_m, 1e-9);
  EXPECT_NEAR(summary.distance_m, 2.0 * 7.0, 0.1) << "the 40 m/s frames from other senders were taken for speed";
}

}  // namespace
}  // namespace retrace::pipeline
