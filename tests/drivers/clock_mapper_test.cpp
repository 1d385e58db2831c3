#include <gtest/gtest.h>

#include "drivers/device/reconnect.h"

namespace retrace::drivers::device {
namespace {

using platform::kNsPerMs;
using platform::kNsPerSecond;
using platform::TimeNs;

// Frames every 100 ms with a transport delay of 2-5 ms; the device clock starts at 1000 s.
struct Feed {
  TimeNs device = 1000 * kNsPerSecond;
  TimeNs host = 50 * kNsPerSecond;
  int frame = 0;
  TimeNs next(ClockMapper& clock) {
    device += 100 * kNsPerMs;
    host += 100 * kNsPerMs;
    ++frame;
    return clock.map(device, host + (2 + frame % 4) * kNsPerMs);
  }
};

TEST(ClockMapper, TransportDelayIsRemovedAndMappedTimesFollowTheDevice) {
  ClockMapper clock;
  Feed feed;
  TimeNs previous = 0;
  for (int i = 0; i < 100; ++i) {
    const TimeNs t = feed.next(clock);
    if (i > 4) {
      // The offset may rise by the allowed drift (200 ppm: 20 us per frame) until a delay bounds it.
      EXPECT_NEAR(static_cast<double>(t - previous), 100.0 * kNsPerMs, 100e3) << "frame " << i;
    }
    EXPECT_LE(t, feed.host + 5 * kNsPerMs);
    EXPECT_GE(t, feed.host);  // the smallest delay seen (2 ms) is taken as the offset's error
    previous = t;
  }
  EXPECT_EQ(clock.steps(), 0u);
}

// A PTP step of the device clock, back or forward: the frames after it are timed at their receive
// time again (within the transport delay), not an hour away, and the step is counted.
TEST(ClockMapper, ADeviceClockThatStepsBackOrForwardIsFollowedAndCounted) {
  for (const TimeNs step : {-3600 * kNsPerSecond, 3600 * kNsPerSecond, -2 * kNsPerSecond}) {
    ClockMapper clock;
    Feed feed;
    for (int i = 0; i < 20; ++i) feed.next(clock);
    feed.device += step;
    for (int i = 0; i < 20; ++i) {
      const TimeNs t = feed.next(clock);
      EXPECT_GT(t, feed.host - 10 * kNsPerMs) << "step " << step << ", frame " << i << " after it";
      EXPECT_LE(t, feed.host + 10 * kNsPerMs) << "step " << step << ", frame " << i << " after it";
    }
    EXPECT_EQ(clock.steps(), 1u) << "step " << step;
    EXPECT_EQ(clock.last_step_ns() > 0, step > 0) << "step " << step;
  }
}

// A frame delivered late (a stalled link) is no step as long as it is within max_delay.
TEST(ClockMapper, ALateFrameWithinMaxDelayIsNoStep) {
  ClockMapper clock(200.0, kNsPerSecond);
  Feed feed;
  for (int i = 0; i < 20; ++i) feed.next(clock);
  const TimeNs on_time = feed.host + 100 * kNsPerMs;  // when it would have arrived
  feed.host += 700 * kNsPerMs;                        // this frame arrives 700 ms late
  const TimeNs late = feed.next(clock);
  feed.host -= 700 * kNsPerMs;
  EXPECT_EQ(clock.steps(), 0u);
  EXPECT_LE(late, on_time + 10 * kNsPerMs) << "a late frame keeps its capture time";
  EXPECT_NEAR(static_cast<double>(feed.next(clock) - late), 100.0 * kNsPerMs, 0.5e6);
}

}  // namespace
}  // namespace retrace::drivers::device
