// Odometry decoding against known speed profiles: integration, interpolation between frames,
// yaw dead reckoning, filtering by signal, and stale-signal detection.
#include "drivers/can/odometry/odometry.h"

#include <cmath>

#include <gtest/gtest.h>

#include "drivers/can/odometry/j1939.h"

namespace retrace::drivers::odometry {
namespace {

using platform::kNsPerMs;
using platform::kNsPerSecond;
using platform::TimeNs;

constexpr std::uint8_t kSpeedSource = 0x00;
constexpr std::uint8_t kYawSource = 0x0B;

std::vector<recording::CanSignal> signals() {
  return {{"wheel_speed", "j1939_ccvs", kSpeedSource, "can0"},
          {"yaw_rate", "j1939_vdc2", kYawSource, "can0"}};
}

// 0 -> 5 m/s in 10 s, then 5 m/s: s(t) = t^2/4 for t <= 10, 25 + 5 (t - 10) after.
double ramp_speed(double t) { return t < 10 ? 0.5 * t : 5.0; }
double ramp_distance(double t) { return t < 10 ? 0.25 * t * t : 25.0 + 5.0 * (t - 10.0); }

OdometryDecoder ramp_decoder(double seconds, TimeNs period_ns = 50 * kNsPerMs) {
  auto decoder = OdometryDecoder::create(signals());
  EXPECT_TRUE(decoder) << decoder.message();
  for (TimeNs t = 0; t <= static_cast<TimeNs>(seconds * kNsPerSecond); t += period_ns) {
    const double ts = platform::ns_to_seconds(t);
    decoder->add(j1939::encode_ccvs(t, ramp_speed(ts), kSpeedSource));
    decoder->add(j1939::encode_vdc2(t + kNsPerMs, 0.1, kYawSource));
  }
  return std::move(decoder).value();
}

// CCVS resolution is 1/256 km/h, i.e. 1.1 mm/s per sample; over 15 s that bounds the error by 2 cm.
constexpr double kDistanceTolerance = 0.02;

TEST(Odometry, IntegratesRampAtSamplesAndBetween) {
  const OdometryDecoder decoder = ramp_decoder(15.0);
  EXPECT_EQ(decoder.counters().speed_frames, 301u);
  for (double t : {0.0, 1.0, 2.525, 7.3331, 9.99, 10.0, 12.025, 15.0}) {
    const auto at = static_cast<TimeNs>(std::llround(t * 1e9));
    auto s = decoder.distance_at(at);
    ASSERT_TRUE(s) << s.message();
    EXPECT_NEAR(*s, ramp_distance(t), kDistanceTolerance) << "t = " << t;
    auto v = decoder.speed_at(at);
    ASSERT_TRUE(v) << v.message();
    EXPECT_NEAR(*v, ramp_speed(t), 0.002) << "t = " << t;
  }
  EXPECT_NEAR(decoder.total_distance_m(), 50.0, kDistanceTolerance);
}

TEST(Odometry, DistanceIsContinuousAndMonotonic) {
  const OdometryDecoder decoder = ramp_decoder(12.0, 100 * kNsPerMs);
  double previous = -1;
  for (TimeNs t = 0; t <= 12 * kNsPerSecond; t += 7 * kNsPerMs) {
    auto s = decoder.distance_at(t);
    ASSERT_TRUE(s) << s.message();
    EXPECT_GE(*s, previous);
    previous = *s;
  }
}

TEST(Odometry, SineProfileMatchesAnalyticIntegral) {
  auto decoder = OdometryDecoder::create(signals());
  ASSERT_TRUE(decoder);
  // v = 3 + 2 sin(t): s = 3t + 2 (1 - cos t). At 20 Hz the trapezoid error is about dt^2/12 * |v''| * T.
  for (TimeNs t = 0; t <= 20 * kNsPerSecond; t += 50 * kNsPerMs) {
    const double ts = platform::ns_to_seconds(t);
    decoder->add(j1939::encode_ccvs(t, 3 + 2 * std::sin(ts), kSpeedSource));
  }
  for (double t : {3.0, 10.01, 19.5}) {
    auto s = decoder->distance_at(static_cast<TimeNs>(t * 1e9));
    ASSERT_TRUE(s) << s.message();
    EXPECT_NEAR(*s, 3 * t + 2 * (1 - std::cos(t)), 0.03) << t;
  }
}

TEST(Odometry, YawIsDeadReckonedFromFirstYawFrame) {
  const OdometryDecoder decoder = ramp_decoder(10.0);
  auto yaw = decoder.yaw_at(kNsPerMs + 5 * kNsPerSecond);
  ASSERT_TRUE(yaw) << yaw.message();
  // 0.1 rad/s quantized to 1/8192 rad/s.
  EXPECT_NEAR(*yaw, 0.5, 5 * 1.3e-4);
  auto sample = decoder.at(5 * kNsPerSecond);
  ASSERT_TRUE(sample);
  ASSERT_TRUE(sample->yaw_rad.has_value());
  EXPECT_FALSE(decoder.yaw_at(0)) << "before the first yaw-rate frame";
}

TEST(Odometry, IgnoresOtherSourcesInterfacesAndNotAvailable) {
  auto decoder = OdometryDecoder::create(signals());
  ASSERT_TRUE(decoder);
  EXPECT_TRUE(decoder->add(j1939::encode_ccvs(0, 1.0, kSpeedSource)));
  EXPECT_FALSE(decoder->add(j1939::encode_ccvs(100 * kNsPerMs, 50.0, 0x22))) << "other source address";
  EXPECT_FALSE(decoder->add(j1939::encode_ccvs(100 * kNsPerMs, 50.0, kSpeedSource), "can1"))
      << "other interface";
  EXPECT_FALSE(decoder->add(j1939::encode_ccvs(100 * kNsPerMs, std::nan(""), kSpeedSource)))
      << "not available";
  EXPECT_FALSE(decoder->add(j1939::encode_ccvs(0, 1.0, kSpeedSource))) << "not after the previous frame";
  EXPECT_TRUE(decoder->add(j1939::encode_ccvs(200 * kNsPerMs, 1.0, kSpeedSource)));
  EXPECT_EQ(decoder->counters().speed_frames, 2u);
  EXPECT_EQ(decoder->counters().not_available, 1u);
  EXPECT_EQ(decoder->counters().out_of_order, 1u);
  EXPECT_NEAR(*decoder->distance_at(200 * kNsPerMs), 0.2, 1e-3);
}

TEST(Odometry, DetectsAndReportsStaleSignal) {
  OdometryOptions options;
  options.stale_timeout_ns = 500 * kNsPerMs;
  auto decoder = OdometryDecoder::create(signals(), options);
  ASSERT_TRUE(decoder);
  for (TimeNs t = 0; t <= 10 * kNsPerSecond; t += 100 * kNsPerMs) {
    if (t > 3 * kNsPerSecond && t < 5 * kNsPerSecond) continue;  // frames lost for 2 s
    decoder->add(j1939::encode_ccvs(t, 2.0, kSpeedSource));
  }
  ASSERT_EQ(decoder->stale_intervals().size(), 1u);
  EXPECT_EQ(decoder->stale_intervals()[0].role, "wheel_speed");
  EXPECT_EQ(decoder->stale_intervals()[0].from_ns, 3 * kNsPerSecond);
  EXPECT_EQ(decoder->stale_intervals()[0].to_ns, 5 * kNsPerSecond);

  auto in_gap = decoder->distance_at(4 * kNsPerSecond);
  ASSERT_FALSE(in_gap);
  EXPECT_NE(in_gap.message().find("stale"), std::string::npos) << in_gap.message();
  auto sample = decoder->at(4 * kNsPerSecond);
  ASSERT_TRUE(sample);
  EXPECT_TRUE(sample->stale);
  EXPECT_TRUE(decoder->distance_at(3200 * kNsPerMs)) << "within the timeout of the last frame";
  // Across the gap the speed was constant, so the trapezoid guess is right.
  EXPECT_NEAR(*decoder->distance_at(10 * kNsPerSecond), 20.0, 0.01);

  EXPECT_TRUE(decoder->distance_at(10 * kNsPerSecond + 400 * kNsPerMs))
      << "last speed held up to the timeout";
  EXPECT_NEAR(*decoder->distance_at(10 * kNsPerSecond + 400 * kNsPerMs), 20.8, 0.01);
  auto past = decoder->distance_at(10 * kNsPerSecond + 600 * kNsPerMs);
  ASSERT_FALSE(past);
  EXPECT_NE(past.message().find("stale"), std::string::npos) << past.message();
  EXPECT_FALSE(decoder->speed_stale_at(10 * kNsPerSecond + 500 * kNsPerMs));
  EXPECT_TRUE(decoder->speed_stale_at(10 * kNsPerSecond + 501 * kNsPerMs));
  EXPECT_FALSE(decoder->distance_at(-1)) << "before the first frame";
}

TEST(Odometry, RejectsBadSignalSpecs) {
  EXPECT_FALSE(OdometryDecoder::create({}));
  EXPECT_FALSE(OdometryDecoder::create({{"wheel_speed", "dbc", 0, "can0"}}));
  EXPECT_FALSE(OdometryDecoder::create(
      {{"wheel_speed", "j1939_ccvs", 0, "can0"}, {"wheel_speed", "j1939_ccvs", 1, "can0"}}));
  EXPECT_FALSE(OdometryDecoder::create({{"steering", "j1939_ccvs", 0, "can0"}}));
  OdometryOptions bad;
  bad.stale_timeout_ns = 0;
  EXPECT_FALSE(OdometryDecoder::create(signals(), bad));
  auto no_yaw = OdometryDecoder::create({{"wheel_speed", "j1939_ccvs", 0, "can0"}});
  ASSERT_TRUE(no_yaw);
  EXPECT_FALSE(no_yaw->yaw_at(0));
}

}  // namespace
}  // namespace retrace::drivers::odometry
