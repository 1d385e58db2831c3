// ReplayDevices: every device of a Recording built at once — one ReplayCamera per camera and one
// CandumpBus per CAN interface, all on one ReplayClock — so `retrace replay`, the pipeline and tests
// wire a recording the same way a vehicle config wires live devices.
//
// Ownership: ReplayDevices owns the clock and the devices; the Recording is borrowed and must
// outlive it. Thread-safety: as documented by each device (one reader thread per device).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "drivers/camera/replay/replay_camera.h"
#include "drivers/can/candump/candump_bus.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_clock.h"

namespace retrace::drivers::replay {

struct ReplayOptions {
  ReplayClock::Mode mode = ReplayClock::Mode::kRecordedPace;
  ReplayCameraOptions camera;
  int passes = 1;  // play the recording this often back to back, each pass later (ReplayPasses)
};

struct ReplayBus {
  std::string interface;  // "can0"
  std::unique_ptr<candump::CandumpBus> bus;
};

class ReplayDevices {
 public:
  // `source` is the wall clock for pacing (borrowed; tests pass a fake one).
  ReplayDevices(const recording::Recording& recording, const ReplayOptions& options,
                ClockSource& source = monotonic_clock());
  ReplayDevices(const ReplayDevices&) = delete;
  ReplayDevices& operator=(const ReplayDevices&) = delete;

  ReplayClock& clock() { return clock_; }
  // How the passes are laid out in time (one pass unless ReplayOptions::passes says more).
  const ReplayPasses& passes() const { return passes_; }
  // In the order of recording.info().cameras.
  std::vector<std::unique_ptr<ReplayCamera>>& cameras() { return cameras_; }
  // One per interface found in can.log, plus one (empty) per interface a signal names but the log
  // lacks, so a missing interface shows up as a stale signal rather than a wiring error.
  std::vector<ReplayBus>& buses() { return buses_; }

  // The first timestamp of the recording (frames and CAN), which the clock maps to start().
  static platform::TimeNs origin_of(const recording::Recording& recording);
  // One pass of the recording: from its origin to its last item, plus one frame interval of its
  // cameras (the coarsest stream), so devices of one recording stay in step from pass to pass.
  static platform::TimeNs pass_period_of(const recording::Recording& recording);

 private:
  ReplayClock clock_;
  ReplayPasses passes_;
  std::vector<std::unique_ptr<ReplayCamera>> cameras_;
  std::vector<ReplayBus> buses_;
};

}  // namespace retrace::drivers::replay
