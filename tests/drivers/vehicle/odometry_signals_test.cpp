// Odometry from DBC signals and wheel-pulse counters, and the [odometry] config table.
#include <cmath>

#include <gtest/gtest.h>

#include "drivers/can/odometry/j1939.h"
#include "drivers/can/odometry/signals.h"
#include "tests/support/test_support.h"

namespace retrace::drivers::odometry {
namespace {

using platform::kNsPerMs;
using platform::kNsPerSecond;
using platform::TimeNs;

constexpr const char* kDbc = R"(BO_ 2566844672 CCVS: 8 ECU
 SG_ WheelBasedVehicleSpeed : 8|16@1+ (0.00390625,0) [0|250.996] "km/h" Retrace
BO_ 291 Wheel: 8 ECU
 SG_ Pulses : 7|16@0+ (1,0) [0|65535] "" Retrace
 SG_ Speed : 16|16@1- (0.01,0) [-300|300] "ft/s" Retrace
)";

TEST(OdometrySignals, DbcSpeedGivesTheSameDistanceAsTheJ1939Preset) {
  auto db = dbc::parse(kDbc, "machine.dbc");
  ASSERT_TRUE(db) << db.message();
  auto signal = signal_from_dbc(*db, "CCVS", "WheelBasedVehicleSpeed", "wheel_speed");
  ASSERT_TRUE(signal) << signal.message();
  EXPECT_EQ(signal->kind, "linear");
  EXPECT_DOUBLE_EQ(signal->si_per_unit, 1.0 / 3.6);
  auto from_dbc = OdometryDecoder::create({*signal});
  auto preset = OdometryDecoder::create({j1939_ccvs_preset(0x00)});
  ASSERT_TRUE(from_dbc) << from_dbc.message();
  ASSERT_TRUE(preset) << preset.message();
  for (TimeNs t = 0; t <= 10 * kNsPerSecond; t += 100 * kNsPerMs) {
    const CanFrame frame = j1939::encode_ccvs(t, 2.0 + std::sin(platform::ns_to_seconds(t)), 0x00);
    EXPECT_TRUE(from_dbc->add(frame));
    EXPECT_TRUE(preset->add(frame));
  }
  EXPECT_GT(preset->total_distance_m(), 19.0);
  EXPECT_NEAR(from_dbc->total_distance_m(), preset->total_distance_m(), 1e-9);
  EXPECT_NEAR(*from_dbc->speed_at(5 * kNsPerSecond + 50 * kNsPerMs),
              *preset->speed_at(5 * kNsPerSecond + 50 * kNsPerMs), 1e-9);
}

TEST(OdometrySignals, UnknownUnitsNeedAnExplicitScale) {
  auto db = dbc::parse(kDbc, "machine.dbc");
  ASSERT_TRUE(db);
  auto signal = signal_from_dbc(*db, "Wheel", "Speed", "wheel_speed");
  ASSERT_FALSE(signal);
  EXPECT_NE(signal.message().find("machine.dbc:5: signal 'Speed': unit 'ft/s'"), std::string::npos)
      << signal.message();
}

// A 16-bit Motorola counter at 50 pulses per metre, driving at 2 m/s with frames at 10 Hz; the
// counter starts just below its wrap.
TEST(OdometrySignals, WheelPulseCounterGivesDistanceAcrossTheWrap) {
  const CanBitField counter{0x123, false, 7, 16, true, false, 1, 0};
  auto decoder = OdometryDecoder::create({wheel_pulse_preset(counter, 50.0)});
  ASSERT_TRUE(decoder) << decoder.message();
  std::uint64_t count = 65000;
  for (int i = 0; i <= 100; ++i) {
    CanFrame frame;
    frame.id = 0x123;
    frame.length = 8;
    insert_raw(counter, count % 65536, frame);
    frame.t_ns = i * 100 * kNsPerMs;
    ASSERT_TRUE(decoder->add(frame));
    count += 10;  // 0.2 m per 100 ms
  }
  EXPECT_NEAR(decoder->total_distance_m(), 20.0, 1e-9);  // 1000 pulses, 465 of them after the wrap
  EXPECT_NEAR(*decoder->distance_at(5 * kNsPerSecond), 10.0, 1e-9);
  EXPECT_NEAR(*decoder->distance_at(5 * kNsPerSecond + 50 * kNsPerMs), 10.1, 1e-9);
  EXPECT_NEAR(*decoder->speed_at(7 * kNsPerSecond + 30 * kNsPerMs), 2.0, 1e-9);
}

TEST(OdometrySignals, SilenceMarksTheCounterStale) {
  const CanBitField counter{0x123, false, 0, 16, false, false, 1, 0};
  OdometryOptions options;
  options.stale_timeout_ns = 300 * kNsPerMs;
  auto decoder = OdometryDecoder::create({wheel_pulse_preset(counter, 10.0)}, options);
  ASSERT_TRUE(decoder) << decoder.message();
  auto feed = [&](TimeNs t, std::uint64_t pulses) {
    CanFrame frame;
    frame.id = 0x123;
    frame.length = 2;
    frame.t_ns = t;
    insert_raw(counter, pulses, frame);
    return decoder->add(frame);
  };
  ASSERT_TRUE(feed(0, 0));
  ASSERT_TRUE(feed(100 * kNsPerMs, 10));
  // The bus goes quiet for 2 s.
  EXPECT_FALSE(decoder->speed_stale_at(300 * kNsPerMs));
  EXPECT_TRUE(decoder->speed_stale_at(500 * kNsPerMs));
  EXPECT_FALSE(decoder->distance_at(600 * kNsPerMs));
  ASSERT_TRUE(feed(2100 * kNsPerMs, 30));
  ASSERT_EQ(decoder->stale_intervals().size(), 1u);
  EXPECT_EQ(decoder->stale_intervals()[0].from_ns, 100 * kNsPerMs);
  auto in_gap = decoder->distance_at(1000 * kNsPerMs);
  ASSERT_FALSE(in_gap);
  EXPECT_NE(in_gap.message().find("stale"), std::string::npos) << in_gap.message();
  EXPECT_NEAR(*decoder->distance_at(2100 * kNsPerMs), 3.0, 1e-9);
  EXPECT_FALSE(decoder->speed_stale_at(2200 * kNsPerMs));
}

TEST(OdometrySignals, RejectsBadSpecs) {
  CanBitField counter{0x123, false, 0, 16, false, false, 1, 0};
  auto no_ppm = OdometryDecoder::create({wheel_pulse_preset(counter, 0)});
  ASSERT_FALSE(no_ppm);
  EXPECT_NE(no_ppm.message().find("pulses_per_metre"), std::string::npos);
  counter.start_bit = 60;
  auto outside = OdometryDecoder::create({wheel_pulse_preset(counter, 10)});
  ASSERT_FALSE(outside);
  EXPECT_NE(outside.message().find("does not fit in 8 bytes"), std::string::npos) << outside.message();
  auto counter_yaw = wheel_pulse_preset(CanBitField{0x1, false, 0, 8, false, false, 1, 0}, 10);
  counter_yaw.role = "yaw_rate";
  EXPECT_FALSE(OdometryDecoder::create({j1939_ccvs_preset(0), counter_yaw}));
}

TEST(OdometrySignals, LoadsTheConfigTableWithADbcFile) {
  testing::ScratchDir dir("odometry-config");
  testing::write_text(dir.path() / "machine.dbc", kDbc);
  const std::string config_path = dir.file("vehicle.toml");
  testing::write_text(config_path, R"([odometry]
stale_timeout_ms = 250
dbc = "machine.dbc"

[[odometry.signals]]
role = "wheel_speed"
kind = "pulse_counter"
message = "Wheel"
signal = "Pulses"
pulses_per_metre = 42.5
interface = "can1"

[[odometry.signals]]
role = "yaw_rate"
kind = "linear"
id = 0x18F00900
extended = true
start_bit = 24
length = 16
factor = 0.0001220703125
offset = -3.92
)");
  auto config = platform::Config::load_file(config_path);
  ASSERT_TRUE(config) << config.message();
  OdometryConfig odometry;
  const auto status = load_options(*config->root().table("odometry"), odometry);
  ASSERT_TRUE(status) << status.message();
  EXPECT_EQ(odometry.options.stale_timeout_ns, 250 * kNsPerMs);
  ASSERT_EQ(odometry.signals.size(), 2u);
  EXPECT_EQ(odometry.signals[0].kind, "pulse_counter");
  EXPECT_EQ(odometry.signals[0].interface, "can1");
  EXPECT_TRUE(odometry.signals[0].field.big_endian);
  EXPECT_DOUBLE_EQ(odometry.signals[0].pulses_per_metre, 42.5);
  EXPECT_EQ(odometry.signals[1].field.id, 0x18F00900u);
  EXPECT_TRUE(odometry.signals[1].field.extended);
}

TEST(OdometrySignals, ConfigErrorsNameFileLineAndKey) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"[odometry]\n[[odometry.signals]]\nrole = \"wheel_speed\"\nkind = \"dbc\"\nmessage = \"A\"\nsignal = "
       "\"B\"\n",
       "needs a DBC file"},
      {"[odometry]\n[[odometry.signals]]\nrole = \"wheel_speed\"\nkind = \"linear\"\nid = 1\nstart_bit = "
       "0\nlength = 8\n"
       "byte_order = \"middle\"\n",
       "v.toml:8: key 'odometry.signals"},
      {"[odometry]\n[[odometry.signals]]\nrole = \"speed\"\nkind = \"j1939_ccvs\"\n",
       "expected \"wheel_speed\""},
      {"[odometry]\nstale_timeout_ms = -1\n", "v.toml:2"},
      // Found writing tests/fuzz/fuzz_pipeline_config: times that overflowed the nanoseconds (UB).
      {"[odometry]\nstale_timeout_ms = inf\n", "at most a day"},
      {"[odometry]\nstale_timeout_ms = nan\n", "at most a day"},
      {"[odometry]\nstale_timeout_ms = 1e300\n", "at most a day"},
      {"[odometry]\n[[odometry.signals]]\nrole = \"yaw_rate\"\nkind = \"j1939_vdc2\"\n",
       "no wheel_speed signal"},
      {"[odometry]\n[[odometry.signals]]\nrole = \"wheel_speed\"\nkind = \"j1939_ccvs\"\nsource = 3\n",
       "source"},
  };
  for (const auto& [text, expected] : cases) {
    auto config = platform::Config::parse(text, "v.toml");
    ASSERT_TRUE(config) << config.message();
    OdometryConfig odometry;
    const auto status = load_options(*config->root().table("odometry"), odometry);
    ASSERT_FALSE(status) << text;
    EXPECT_NE(status.message().find(expected), std::string::npos) << text << "\n -> " << status.message();
  }
}

}  // namespace
}  // namespace retrace::drivers::odometry
