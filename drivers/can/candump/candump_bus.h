// CandumpBus: a CanBus that replays logged CAN frames (the can.log of a Recording, or any can-utils
// `candump -l` file) of one interface, paced by the ReplayClock shared with the recording's cameras.
// Frames come out with their logged timestamps in CanFrame::t_ns (the recording's clock).
//
// Thread-safety: read() is called from one thread (the CAN thread); name() from any.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "drivers/can/can_bus.h"
#include "drivers/recording/recording.h"
#include "drivers/replay/replay_clock.h"
#include "platform/result.h"

namespace retrace::drivers::candump {

class CandumpBus final : public CanBus {
 public:
  // `clock` is borrowed and must outlive the bus. `frames` must be in time order (parse_log and
  // Recording::open guarantee it).
  // `passes`: how often the frames play, each pass passes.offset_ns(pass) later.
  CandumpBus(std::string name, std::vector<CanFrame> frames, ReplayClock& clock,
             const ReplayPasses& passes = {});

  // The frames of `interface` in a recording ("candump:DIR/can.log#can0").
  static std::unique_ptr<CandumpBus> from_recording(const recording::Recording& recording,
                                                    const std::string& interface, ReplayClock& clock,
                                                    const ReplayPasses& passes = {});
  // The frames of `interface` in a candump log file (all interfaces if `interface` is empty).
  static platform::Result<std::unique_ptr<CandumpBus>> open_log(const std::string& path,
                                                                const std::string& interface,
                                                                ReplayClock& clock);

  std::string name() const override { return name_; }
  // kOk with the next frame once it is due, kTimeout if it is not due within timeout_ns (negative:
  // wait as long as needed), kEndOfStream after the last frame of the last pass.
  ReadResult read(CanFrame& frame, platform::TimeNs timeout_ns) override;

  std::size_t size() const { return frames_.size(); }
  std::size_t position() const { return next_; }

 private:
  std::string name_;
  std::vector<CanFrame> frames_;
  std::size_t next_ = 0;
  ReplayClock& clock_;
  ReplayPasses passes_;
  int pass_ = 0;
};

}  // namespace retrace::drivers::candump
