// Fuzzes the frames.csv parser against a two-camera rig.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/recording/recording.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::drivers::recording;
  static const std::vector<CameraCalibration> cameras = [] {
    std::vector<CameraCalibration> rig(2);
    rig[0].name = "left";
    rig[1].name = "right";
    return rig;
  }();
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto entries = parse_frames_csv(text, "frames.csv", cameras);
  if (!entries) return 0;
  for (std::size_t i = 1; i < entries->size(); ++i) {
    if ((*entries)[i].t_ns < (*entries)[i - 1].t_ns) __builtin_trap();  // promised: ordered by time
  }
  return 0;
}
