// CandumpBus: replays logged CAN frames through the shared ReplayClock.
#include "drivers/can/candump/candump_bus.h"

#include "drivers/can/candump/candump.h"
#include "platform/text.h"

namespace retrace::drivers::candump {

CandumpBus::CandumpBus(std::string name, std::vector<CanFrame> frames, ReplayClock& clock,
                       const ReplayPasses& passes)
    : name_(std::move(name)), frames_(std::move(frames)), clock_(clock), passes_(passes) {}

std::unique_ptr<CandumpBus> CandumpBus::from_recording(const recording::Recording& recording,
                                                       const std::string& interface, ReplayClock& clock,
                                                       const ReplayPasses& passes) {
  std::vector<CanFrame> frames;
  const auto& names = recording.can_interfaces();
  const auto& which = recording.can_frame_interface();
  for (std::size_t i = 0; i < recording.can_frames().size(); ++i) {
    if (names[which[i]] == interface) frames.push_back(recording.can_frames()[i]);
  }
  return std::make_unique<CandumpBus>(fmt::format("candump:{}/can.log#{}", recording.directory(), interface),
                                      std::move(frames), clock, passes);
}

platform::Result<std::unique_ptr<CandumpBus>> CandumpBus::open_log(const std::string& path,
                                                                   const std::string& interface,
                                                                   ReplayClock& clock) {
  const auto text = platform::read_file(path);
  if (!text) return platform::make_error("{}: cannot read the file", path);
  auto records = parse_log(*text, path);
  if (!records) return records.error();
  std::vector<CanFrame> frames;
  frames.reserve(records->size());
  for (const auto& record : records.value()) {
    if (interface.empty() || record.interface == interface) frames.push_back(record.frame);
  }
  const std::string name =
      interface.empty() ? fmt::format("candump:{}", path) : fmt::format("candump:{}#{}", path, interface);
  return std::make_unique<CandumpBus>(name, std::move(frames), clock);
}

ReadResult CandumpBus::read(CanFrame& frame, platform::TimeNs timeout_ns) {
  if (next_ >= frames_.size()) {
    if (frames_.empty() || passes_.last(pass_)) return {ReadStatus::kEndOfStream, {}};
    ++pass_;
    next_ = 0;
  }
  const platform::TimeNs t_ns = frames_[next_].t_ns + passes_.offset_ns(pass_);
  if (!clock_.wait_until(t_ns, timeout_ns)) return {ReadStatus::kTimeout, {}};
  frame = frames_[next_++];
  frame.t_ns = t_ns;
  return {ReadStatus::kOk, {}};
}

}  // namespace retrace::drivers::candump
