// `retrace run` with a rig of several cameras, as a vehicle config declares one: three
// [cameras.*] sections (a front stereo pair and a rear fisheye, each a camera of a synthetic
// recording played on the live clock, the file-backed stand-in for live drivers) and its CAN log,
// with pipeline.cameras = [0, 2] and the rig's calibration in pipeline.rig. The run must undistort
// the rear fisheye ([lens]), give every keyframe a rear view, report the rig's cameras with their
// counts, and end cleanly when the recording does.
#include <fstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

constexpr const char* kRigWorld = R"(name = "live-rig"
[terrain]
margin_m = 60
[road]
main_length_m = 40
[route]
speed_min_mps = 2.5
speed_max_mps = 3.0
stops_per_km = 0
[camera]
fps = 5
[[cameras]]
name = "rear"
lens = "fisheye"
hfov_deg = 180
forward_m = -1.0
yaw_deg = 180
)";

std::string replay_camera(const std::string& name) {
  return "[cameras." + name + "]\nkind = \"replay\"\nrecording = \"rec\"\ncamera = \"" + name + "\"\n\n";
}

TEST(RetraceRun, ARigOfThreeCamerasWithARearFisheyeGivesEveryKeyframeARearView) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  if (testing::run_command(binary + " synth --help") != 0) GTEST_SKIP() << "a build without retrace synth";
  testing::ScratchDir dir("rig-run");
  testing::write_text(dir.path() / "world.toml", kRigWorld);
  std::string synth_out;
  const int synth =
      testing::run_command(binary + " --log-level warn synth --world " + dir.file("world.toml") +
                               " --seed 4 --frames 40 --out " + dir.file("rec"),
                           &synth_out);
  if (synth != 0 && synth_out.find("EGL") != std::string::npos) GTEST_SKIP() << "no renderer: " << synth_out;
  ASSERT_EQ(synth, 0) << synth_out;

  testing::write_text(dir.path() / "vehicle.toml",
                      replay_camera("left") + replay_camera("right") + replay_camera("rear") +
                          "[can.can0]\nkind = \"candump\"\nfile = \"rec/can.log\"\n\n"
                          "[odometry]\n[[odometry.signals]]\nrole = \"wheel_speed\"\nkind = \"j1939_ccvs\"\n"
                          "source_address = 0\ninterface = \"can0\"\n\n"
                          "[pipeline]\ncameras = [0, 2]\nrig = \"rec/recording.yaml\"\n\n"
                          "[match]\nmin_database = 100\n\n"
                          "[models]\nplace = \"" +
                          std::string(RETRACE_SOURCE_DIR) + "/models/shipped/place.safetensors" +
                          "\"\n\n[events]\nkeyframes = true\n");
  const std::string events = dir.file("events.jsonl");
  std::string printed;
  const int rc = testing::run_command(
      binary + " run --config " + dir.file("vehicle.toml") + " --events " + events, &printed);
  ASSERT_EQ(rc, 0) << printed;
  EXPECT_NE(printed.find("camera 'rear': fisheye 180 deg undistorted"), std::string::npos) << printed;
  EXPECT_NE(
      printed.find("camera 2 (rear), read alongside: 0 unreadable, 0 dropped, missing from 0 keyframes"),
      std::string::npos)
      << printed;

  std::ifstream in(events);
  int keyframes = 0, with_rear_view = 0;
  for (std::string line; std::getline(in, line);) {
    const auto j = nlohmann::json::parse(line);
    if (j["type"] != "keyframe") continue;
    ++keyframes;
    if (j.contains("views")) {
      for (const auto& v : j["views"]) with_rear_view += v == 2 ? 1 : 0;
    }
  }
  EXPECT_GE(keyframes, 3);
  EXPECT_EQ(with_rear_view, keyframes) << "every keyframe carries the rear camera's view";
}

}  // namespace
}  // namespace retrace::tools
