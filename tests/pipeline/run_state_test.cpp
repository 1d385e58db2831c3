#include "pipeline/run_state.h"

#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace retrace::pipeline {
namespace {

constexpr platform::TimeNs kMs = platform::kNsPerMs;

TEST(CameraGapTracker, GoodFramesOpenNoGap) {
  CameraGapTracker gaps;
  for (std::uint64_t i = 0; i < 5; ++i)
    EXPECT_FALSE(gaps.on_frame(i, static_cast<platform::TimeNs>(i) * 100 * kMs));
  EXPECT_FALSE(gaps.in_gap());
  EXPECT_EQ(gaps.frame_errors(), 0u);
  EXPECT_EQ(gaps.camera_dropped(), 0u);
}

TEST(CameraGapTracker, FailedReadsOpenOneGapThatTheNextFrameCloses) {
  CameraGapTracker gaps;
  EXPECT_FALSE(gaps.on_frame(0, 1000 * kMs));
  EXPECT_TRUE(gaps.on_error());   // opens
  EXPECT_FALSE(gaps.on_error());  // same gap
  EXPECT_FALSE(gaps.on_error());
  EXPECT_TRUE(gaps.in_gap());
  const auto closed = gaps.on_frame(4, 1400 * kMs);
  ASSERT_TRUE(closed);
  EXPECT_DOUBLE_EQ(closed->gap_ms, 400.0);
  EXPECT_EQ(closed->errors, 3u);
  EXPECT_FALSE(gaps.in_gap());
  EXPECT_EQ(gaps.frame_errors(), 3u);
  // Sequence 1..3 were the failed reads, not frames the camera lost.
  EXPECT_EQ(gaps.camera_dropped(), 0u);
  // A second gap counts its own errors.
  EXPECT_TRUE(gaps.on_error());
  const auto again = gaps.on_frame(6, 1600 * kMs);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->errors, 1u);
  EXPECT_DOUBLE_EQ(again->gap_ms, 200.0);
  EXPECT_EQ(gaps.frame_errors(), 4u);
}

TEST(CameraGapTracker, SequenceGapsBeyondTheFailedReadsAreCameraDrops) {
  CameraGapTracker gaps;
  gaps.on_frame(10, 0);
  gaps.on_frame(13, 100 * kMs);  // 11 and 12 lost by the driver
  EXPECT_EQ(gaps.camera_dropped(), 2u);
  gaps.on_error();
  gaps.on_frame(20, 200 * kMs);  // 14..19: one failed read, five lost
  EXPECT_EQ(gaps.camera_dropped(), 7u);
  gaps.on_frame(21, 300 * kMs);
  EXPECT_EQ(gaps.camera_dropped(), 7u);
}

TEST(StatsTimer, DueEveryIntervalFromTheFirstTime) {
  StatsTimer timer(1.0);
  EXPECT_FALSE(timer.due(5'000 * kMs));  // starts the first interval
  EXPECT_FALSE(timer.due(5'900 * kMs));
  EXPECT_TRUE(timer.due(6'000 * kMs));
  EXPECT_FALSE(timer.due(6'500 * kMs));
  EXPECT_TRUE(timer.due(7'200 * kMs));
  EXPECT_FALSE(timer.due(8'100 * kMs));  // from 7.2 s
  EXPECT_TRUE(timer.due(8'200 * kMs));
}

TEST(StatsTimer, NoIntervalNoStats) {
  for (double interval : {0.0, -1.0}) {
    StatsTimer timer(interval);
    for (int i = 1; i < 100; ++i) EXPECT_FALSE(timer.due(static_cast<platform::TimeNs>(i) * 1000 * kMs));
  }
}

class Recorder : public EventSink {
 public:
  explicit Recorder(std::vector<std::string>& lines, bool fail) : lines_(lines), fail_(fail) {}
  void write(std::string_view line) override {
    lines_.emplace_back(line);
    if (fail_) count_failure("test");
  }
  void flush() override { ++flushes; }
  int flushes = 0;

 private:
  std::vector<std::string>& lines_;
  bool fail_;
};

TEST(EventEmitter, WritesEveryLineToEverySinkAndSumsFailures) {
  std::vector<std::string> a, b;
  std::vector<std::unique_ptr<EventSink>> sinks;
  sinks.push_back(std::make_unique<Recorder>(a, false));
  sinks.push_back(std::make_unique<Recorder>(b, true));
  EventEmitter events(sinks);
  events.write("one");
  events.write("two");
  EXPECT_EQ(a, (std::vector<std::string>{"one", "two"}));
  EXPECT_EQ(b, a);
  EXPECT_EQ(events.flush(), 2u);
  EXPECT_EQ(static_cast<Recorder&>(*sinks[0]).flushes, 1);
  EXPECT_EQ(static_cast<Recorder&>(*sinks[1]).flushes, 1);
}

TEST(MapWriter, WithoutAMapNothingIsWrittenOrFailed) {
  MapWriter map;
  EXPECT_FALSE(map.attached());
  map.add_loop_closure(LoopClosureEvent{});
  EXPECT_EQ(map.failures(), 0u);
}

}  // namespace
}  // namespace retrace::pipeline
