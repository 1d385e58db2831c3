// ReplayDevices: builds the replay cameras and CAN buses of a recording on one clock.
#include "drivers/replay/replay_devices.h"

#include <algorithm>

namespace retrace::drivers::replay {

platform::TimeNs ReplayDevices::origin_of(const recording::Recording& recording) {
  platform::TimeNs origin = 0;
  bool any = false;
  auto consider = [&](platform::TimeNs t) {
    origin = any ? std::min(origin, t) : t;
    any = true;
  };
  if (!recording.frames().empty()) consider(recording.frames().front().t_ns);  // frames are time-sorted
  if (!recording.can_frames().empty()) consider(recording.can_frames().front().t_ns);
  return origin;
}

platform::TimeNs ReplayDevices::pass_period_of(const recording::Recording& recording) {
  platform::TimeNs last = origin_of(recording);
  if (!recording.frames().empty()) last = std::max(last, recording.frames().back().t_ns);
  if (!recording.can_frames().empty()) last = std::max(last, recording.can_frames().back().t_ns);
  const std::size_t cameras = std::max<std::size_t>(recording.info().cameras.size(), 1);
  const std::size_t items =
      recording.frames().empty() ? recording.can_frames().size() : recording.frames().size() / cameras;
  return ReplayPasses::period_of(origin_of(recording), last, items);
}

ReplayDevices::ReplayDevices(const recording::Recording& recording, const ReplayOptions& options,
                             ClockSource& source)
    : clock_(options.mode, origin_of(recording), source),
      passes_{options.passes, options.passes == 1 ? 0 : pass_period_of(recording)} {
  // At recorded pace the cameras behave as live ones: a frame with no free buffer is lost.
  ReplayCameraOptions camera = options.camera;
  camera.drop_when_no_buffer = options.mode == ReplayClock::Mode::kRecordedPace;
  for (std::size_t i = 0; i < recording.info().cameras.size(); ++i) {
    cameras_.push_back(std::make_unique<ReplayCamera>(recording, static_cast<int>(i), clock_, camera, passes_));
  }
  std::vector<std::string> interfaces = recording.can_interfaces();
  for (const auto& signal : recording.info().can_signals) {
    if (std::find(interfaces.begin(), interfaces.end(), signal.interface) == interfaces.end()) {
      interfaces.push_back(signal.interface);
    }
  }
  for (const auto& interface : interfaces) {
    buses_.push_back({interface, candump::CandumpBus::from_recording(recording, interface, clock_, passes_)});
  }
}

}  // namespace retrace::drivers::replay
