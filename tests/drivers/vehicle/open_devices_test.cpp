// The [cameras.*] and [can.*] sections of a vehicle config (drivers/device/open_devices.h): every
// kind read into its driver's options, errors naming file, line and key, and the replay kinds
// opened and played on the live clock.
#include "drivers/device/open_devices.h"

#include <gtest/gtest.h>

#include "drivers/camera/aravis/aravis_camera.h"
#include "drivers/camera/v4l2/v4l2_camera.h"
#include "drivers/can/candump/candump.h"
#include "drivers/can/odometry/j1939.h"
#include "drivers/can/slcan/slcan_bus.h"
#include "drivers/can/socketcan/socketcan_bus.h"
#include "drivers/replay/live_replay.h"
#include "platform/clock.h"
#include "tests/support/test_support.h"

namespace retrace::drivers::device {
namespace {

platform::Result<DeviceConfig> parse(const std::string& text, const std::string& base = "/etc/retrace") {
  auto config = platform::Config::parse(text, "vehicle.toml");
  if (!config) return config.error();
  return load_device_config(config->root(), base);
}

// A section's options as its kind's type (a test failure, not a crash, when they are another).
template <typename T>
const T& options_of(const DeviceSection& section) {
  const T* options = section.options_as<T>();
  EXPECT_NE(options, nullptr) << section.name << " (kind " << section.kind << ")";
  static const T kNone{};
  return options != nullptr ? *options : kNone;
}

void expect_error(const std::string& text, const std::string& where, const std::string& what) {
  auto config = parse(text);
  ASSERT_FALSE(config) << text;
  EXPECT_NE(config.message().find(where), std::string::npos) << config.message();
  EXPECT_NE(config.message().find(what), std::string::npos) << config.message();
}

TEST(DeviceConfig, ReadsEveryKindInFileOrder) {
  auto config = parse(R"(
[cameras.right]
kind = "v4l2"
device = "/dev/video2"
pixel_format = "mjpeg"
width = 1280
height = 720
[cameras.left]
kind = "replay"
recording = "runs/r1"
camera = "left"
output = "gray8"
[can.can1]
kind = "socketcan"
error_frames = false
[can.adapter]
kind = "slcan"
device = "/dev/ttyACM0"
bitrate = 500000
[can.can0]
kind = "candump"
file = "logs/drive.log"
loop = true
)");
  ASSERT_TRUE(config) << config.message();
  ASSERT_EQ(config->cameras.size(), 2U);
  // The file's order, not the alphabet: the first camera is pipeline.camera = 0.
  EXPECT_EQ(config->cameras[0].name, "right");
  const auto& v4l2 = options_of<v4l2::V4l2Options>(config->cameras[0]);
  EXPECT_EQ(v4l2.device, "/dev/video2");
  EXPECT_EQ(v4l2.width, 1280);
  EXPECT_EQ(v4l2.live.camera_index, 0);
  EXPECT_EQ(config->cameras[1].kind, "replay");
  const auto& replayed = options_of<replay::ReplayCameraConfig>(config->cameras[1]);
  EXPECT_EQ(replayed.recording, "/etc/retrace/runs/r1");  // relative to the config's folder
  EXPECT_EQ(replayed.output, PixelFormat::kGray8);
  EXPECT_NE(config->cameras[1].where.find("vehicle.toml:8"), std::string::npos) << config->cameras[1].where;

  ASSERT_EQ(config->buses.size(), 3U);
  EXPECT_EQ(config->buses[0].name, "can1");
  const auto& socketcan = options_of<socketcan::SocketCanOptions>(config->buses[0]);
  EXPECT_EQ(socketcan.interface, "can1");  // the section's name unless `interface` says otherwise
  EXPECT_FALSE(socketcan.error_frames);
  EXPECT_EQ(options_of<slcan::SlcanOptions>(config->buses[1]).bitrate, 500000);
  const auto& candump = options_of<replay::CandumpBusConfig>(config->buses[2]);
  EXPECT_EQ(candump.file, "/etc/retrace/logs/drive.log");
  EXPECT_EQ(candump.interface, "can0");
  EXPECT_TRUE(candump.loop);
}

TEST(DeviceConfig, AravisAndLibcameraKindsWhenCompiledIn) {
  const auto kinds = camera_kinds();
  const bool aravis = std::find(kinds.begin(), kinds.end(), "aravis") != kinds.end();
  auto config = parse("[cameras.gige]\nkind = \"aravis\"\ncamera = \"Fake_1\"\nfps = 10\n");
  if (!aravis) {
    ASSERT_FALSE(config);
    EXPECT_NE(config.message().find("not compiled into this build"), std::string::npos) << config.message();
    GTEST_SKIP() << "built without Aravis";
  }
  ASSERT_TRUE(config) << config.message();
  const auto& options = options_of<aravis::AravisOptions>(config->cameras[0]);
  EXPECT_EQ(options.camera, "Fake_1");
  ASSERT_TRUE(options.fps);
  EXPECT_EQ(*options.fps, 10.0);
}

TEST(DeviceConfig, ErrorsNameFileLineAndKey) {
  // A driver's own key, wrong type: its line and dotted path.
  expect_error("[cameras.left]\nkind = \"v4l2\"\n\nwidth = \"wide\"\n", "vehicle.toml:4", "cameras.left.width");
  // A misspelt key of a driver.
  expect_error("[can.can0]\nkind = \"slcan\"\nbitrat = 250000\n", "vehicle.toml:3", "can.can0.bitrat");
  // An unknown kind lists the kinds compiled in.
  expect_error("[cameras.left]\n\nkind = \"firewire\"\n", "vehicle.toml:3", "kinds compiled in: v4l2");
  expect_error("[can.can0]\nkind = \"lin\"\n", "vehicle.toml:2", "socketcan, slcan, candump");
  // A section without a kind, and a replay kind without its file.
  expect_error("[cameras.left]\ndevice = \"/dev/video0\"\n", "vehicle.toml", "missing key 'cameras.left.kind'");
  expect_error("[can.can0]\nkind = \"candump\"\n", "vehicle.toml", "missing key 'can.can0.file'");
  expect_error("[cameras.left]\nkind = \"replay\"\nrecording = \"r\"\noutput = \"rgb\"\n", "vehicle.toml:4",
               "cameras.left.output");
  // A section that is not a table.
  expect_error("cameras = 3\n", "vehicle.toml:1", "expected a table");
}

TEST(DeviceConfig, TheExampleConfigsRead) {
  for (const char* name : {"vehicle.toml", "aravis-fake.toml"}) {
    const std::string path = std::string(RETRACE_SOURCE_DIR) + "/config/" + name;
    auto file = platform::Config::load_file(path);
    ASSERT_TRUE(file) << file.message();
    auto config = load_device_config(file->root(), std::string(RETRACE_SOURCE_DIR) + "/config");
    ASSERT_TRUE(config) << config.message();
    EXPECT_EQ(config->cameras.size(), 1U) << name;
    EXPECT_EQ(config->buses.size(), 1U) << name;
    EXPECT_EQ(config->buses[0].name, "can0") << name;
  }
}

TEST(DeviceConfig, ADeviceThatCannotOpenIsNamed) {
  testing::ScratchDir dir("open-devices");
  auto config = parse("[can.can0]\nkind = \"candump\"\nfile = \"missing.log\"\n", dir.path().string());
  ASSERT_TRUE(config) << config.message();
  auto devices = open_devices(*config);
  ASSERT_FALSE(devices);
  EXPECT_NE(devices.message().find("CAN 'can0' (vehicle.toml:1)"), std::string::npos) << devices.message();
  EXPECT_NE(devices.message().find("missing.log"), std::string::npos) << devices.message();
}

TEST(DeviceConfig, ACandumpBusPlaysOnTheLiveClockAndLoops) {
  testing::ScratchDir dir("open-devices");
  // Three frames 10 ms apart, logged at some time long ago.
  std::string log;
  const platform::TimeNs logged = 1'700'000'000 * platform::kNsPerSecond;
  for (int i = 0; i < 3; ++i) {
    log += candump::format_line(j1939::encode_ccvs(logged + i * 10 * platform::kNsPerMs, 2.0, 0), "can0") + "\n";
  }
  testing::write_text(dir.path() / "drive.log", log);
  auto config = parse("[can.can0]\nkind = \"candump\"\nfile = \"drive.log\"\nloop = true\n", dir.path().string());
  ASSERT_TRUE(config) << config.message();
  auto devices = open_devices(*config);
  ASSERT_TRUE(devices) << devices.message();
  ASSERT_EQ((*devices)->buses().size(), 1U);
  auto& bus = *(*devices)->buses()[0].bus;
  const platform::TimeNs before = platform::now_ns();
  (*devices)->start();
  std::vector<platform::TimeNs> times;
  for (int i = 0; i < 7; ++i) {
    CanFrame frame;
    ASSERT_EQ(bus.read(frame, -1).status, ReadStatus::kOk);
    EXPECT_EQ(j1939::decode_ccvs_speed_mps(frame).value_or(-1), j1939::decode_ccvs_speed_mps(
                                                                    j1939::encode_ccvs(0, 2.0, 0)).value());
    times.push_back(frame.t_ns);
  }
  // Stamped on the pipeline clock, not the log's, keeping the logged spacing; the second pass
  // continues one frame interval after the first ended.
  EXPECT_GE(times[0], before);
  EXPECT_LT(times[0], logged);
  const std::vector<platform::TimeNs> expected_offsets = {0, 10, 20, 30, 40, 50, 60};
  for (std::size_t i = 0; i < times.size(); ++i) {
    EXPECT_EQ(times[i] - times[0], expected_offsets[i] * platform::kNsPerMs) << i;
  }
}

}  // namespace
}  // namespace retrace::drivers::device
