#include "pipeline/run_state.h"

#include "platform/log.h"

namespace retrace::pipeline {

std::optional<CameraGapTracker::Closed> CameraGapTracker::on_frame(std::uint64_t sequence,
                                                                   platform::TimeNs t_capture_ns) {
  // A driver that had no free buffer when a frame came (the consumer held them all) loses it and
  // says so by a gap in the sequence; frames skipped as unreadable are counted already.
  if (last_sequence_ && sequence > *last_sequence_ + 1) {
    const std::uint64_t gap = sequence - *last_sequence_ - 1;
    camera_dropped_.fetch_add(gap > errors_since_frame_ ? gap - errors_since_frame_ : 0);
  }
  last_sequence_ = sequence;
  errors_since_frame_ = 0;
  std::optional<Closed> closed;
  if (in_gap_) {
    closed = Closed{platform::ns_to_ms(t_capture_ns - last_good_ns_), gap_errors_};
    in_gap_ = false;
  }
  last_good_ns_ = t_capture_ns;
  return closed;
}

bool CameraGapTracker::on_error() {
  ++frame_errors_;
  ++errors_since_frame_;
  const bool opened = !in_gap_;
  if (opened) {
    in_gap_ = true;
    gap_errors_ = 0;
  }
  ++gap_errors_;
  return opened;
}

void EventEmitter::write(const std::string& line) {
  std::lock_guard lock(mutex_);
  for (auto& sink : sinks_) sink->write(line);
}

std::uint64_t EventEmitter::flush() {
  std::lock_guard lock(mutex_);
  std::uint64_t failures = 0;
  for (auto& sink : sinks_) {
    sink->flush();
    failures += sink->failures();
  }
  return failures;
}

void MapWriter::add_keyframe(const KeyframeRecord& record) {
  if (map_ == nullptr) return;
  std::lock_guard lock(mutex_);
  if (auto status = map_->add_keyframe(record); !status) failure(status.message());
}

void MapWriter::add_loop_closure(const LoopClosureEvent& closure) {
  if (map_ == nullptr) return;
  std::lock_guard lock(mutex_);
  if (auto status = map_->add_loop_closure(closure); !status) failure(status.message());
}

std::uint64_t MapWriter::failures() const {
  std::lock_guard lock(mutex_);
  return failures_;
}

void MapWriter::failure(const std::string& message) {
  if (failures_++ == 0) {
    platform::logger("pipeline")
        ->error("map {}: {} (the run goes on without storing)", map_->path(), message);
  }
}

StatsTimer::StatsTimer(double interval_s)
    : enabled_(interval_s > 0),
      interval_ns_(enabled_ ? static_cast<platform::TimeNs>(interval_s * 1e9) : 0) {}

bool StatsTimer::due(platform::TimeNs t_ns) {
  if (!enabled_) return false;
  if (last_ns_ == 0) last_ns_ = t_ns;
  if (t_ns - last_ns_ < interval_ns_) return false;
  last_ns_ = t_ns;
  return true;
}

}  // namespace retrace::pipeline
