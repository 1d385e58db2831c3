// What the `retrace record` / `retrace run` tests share: a vehicle config on Aravis' in-process
// fake camera and a CAN log of J1939 wheel speed played through the candump bus, a child process
// of the retrace binary with its output in a file, and waiting for a condition without assuming
// how fast the machine is (tests/support/child_process.h).
#pragma once

#include <algorithm>
#include <string>
#include <vector>

#include "drivers/can/candump/candump.h"
#include "drivers/can/odometry/j1939.h"
#include "drivers/can/odometry/odometry.h"
#include "drivers/can/odometry/signals.h"
#include "platform/text.h"
#include "tests/support/child_process.h"
#include "tests/support/test_support.h"

namespace retrace::testing {

// 1 s of CCVS at 50 Hz, speeding up from 1 to 3 m/s, logged long ago (the bus restamps it).
inline std::vector<drivers::CanFrame> wheel_speed_log() {
  std::vector<drivers::CanFrame> frames;
  const platform::TimeNs start = 1'600'000'000 * platform::kNsPerSecond;
  for (int i = 0; i < 50; ++i) {
    frames.push_back(drivers::j1939::encode_ccvs(start + i * 20 * platform::kNsPerMs, 1.0 + i * 0.04, 0));
  }
  return frames;
}

inline void write_log(const std::filesystem::path& path, const std::vector<drivers::CanFrame>& frames) {
  std::string text;
  for (const auto& frame : frames) text += drivers::candump::format_line(frame, "can0") + "\n";
  write_text(path, text);
}

// The distance odometry makes of `frames` (the decoder the recorder and replay use).
inline double distance_of(const std::vector<drivers::CanFrame>& frames) {
  auto decoder = drivers::odometry::OdometryDecoder::create({drivers::odometry::j1939_ccvs_preset(0)}, {});
  if (!decoder) return -1;
  for (const auto& frame : frames) decoder->add(frame, "can0");
  return decoder->total_distance_m();
}

inline std::string fake_camera_config(int width, int height, double fps, const std::string& can_log) {
  return "[cameras.left]\nkind = \"aravis\"\ncamera = \"Fake_1\"\npixel_format = \"Mono8\"\nwidth = " +
         std::to_string(width) + "\nheight = " + std::to_string(height) + "\nfps = " + std::to_string(fps) +
         "\noutput = \"gray8\"\n\n[can.can0]\nkind = \"candump\"\nfile = \"" + can_log +
         "\"\n\n[odometry]\n[[odometry.signals]]\nrole = \"wheel_speed\"\nkind = \"j1939_ccvs\"\n"
         "source_address = 0\ninterface = \"can0\"\n";
}

inline std::size_t count_lines(const std::string& path) {
  const auto text = platform::read_file(path).value_or("");
  return static_cast<std::size_t>(std::count(text.begin(), text.end(), '\n'));
}

}  // namespace retrace::testing
