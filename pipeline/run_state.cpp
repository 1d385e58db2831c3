#include "pipeline/run_state.h"

#include <algorithm>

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

EventEmitter::Counts EventEmitter::flush() {
  std::lock_guard lock(mutex_);
  Counts counts;
  for (auto& sink : sinks_) {
    sink->flush();
    counts.failures += sink->failures();
    counts.pending += sink->pending();
    counts.written_late += sink->written_late();
    counts.lost += sink->lost();
  }
  return counts;
}

std::optional<WriterHealth> MapWriter::add_keyframe(const KeyframeRecord& record) {
  if (map_ == nullptr) return std::nullopt;
  std::size_t bytes = sizeof(StoredKeyframe) + record.codes.size() + record.branch.size() * sizeof(float) +
                      record.thumbnail.size() + record.geometry.size();
  for (const ViewRecord& v : record.views) bytes += sizeof(StoredView) + v.codes.size() + v.geometry.size();
  // The record borrows its data for the call: it is written as it is, and copied only to wait.
  auto keep = [&record] {
    StoredKeyframe owned;
    owned.info = record.info;
    owned.codes.assign(record.codes.begin(), record.codes.end());
    owned.scale = record.scale;
    owned.branch.assign(record.branch.begin(), record.branch.end());
    owned.thumbnail.assign(record.thumbnail.begin(), record.thumbnail.end());
    owned.geometry.assign(record.geometry.begin(), record.geometry.end());
    owned.odometry = record.odometry;
    for (const ViewRecord& v : record.views) {
      owned.views.push_back(
          {v.camera, {v.codes.begin(), v.codes.end()}, v.scale, {v.geometry.begin(), v.geometry.end()}});
    }
    return Item(std::move(owned));
  };
  std::lock_guard lock(mutex_);
  return add([&] { return map_->add_keyframe(record); }, keep, bytes);
}

std::optional<WriterHealth> MapWriter::add_loop_closure(const LoopClosureEvent& closure) {
  if (map_ == nullptr) return std::nullopt;
  std::lock_guard lock(mutex_);
  return add([&] { return map_->add_loop_closure(closure); }, [&closure] { return Item(closure); },
             sizeof(LoopClosureEvent) + closure.reason.size());
}

platform::Status MapWriter::write(const Item& item) {
  if (const auto* closure = std::get_if<LoopClosureEvent>(&item)) return map_->add_loop_closure(*closure);
  const auto& k = std::get<StoredKeyframe>(item);
  std::vector<ViewRecord> views;
  for (const StoredView& v : k.views) views.push_back({v.camera, v.codes, v.scale, v.geometry});
  KeyframeRecord record = k.record();
  record.views = views;
  return map_->add_keyframe(record);
}

// A write the map refuses for the item itself (a duplicate keyframe, a session never begun: SQLite
// says "constraint failed"), not for want of space: no retry would take it, and left waiting it
// would hold up everything after it.
bool MapWriter::refused_for_itself(const platform::Status& status) {
  return status.message().find("constraint failed") != std::string::npos;
}

void MapWriter::drop_refused(const platform::Status& status) {
  ++health_.lost;
  platform::logger("pipeline")->error("map {}: {} (dropped and counted: no retry would store it)", map_->path(),
                                      status.message());
}

bool MapWriter::drain(bool force) {
  if (backlog_.empty()) return true;
  const platform::TimeNs now = platform::now_ns();
  if (!force && now < next_retry_ns_) return false;
  while (!backlog_.empty()) {
    if (auto status = write(backlog_.front().first); !status) {
      ++health_.failed_writes;
      health_.message = status.message();
      if (refused_for_itself(status)) {
        drop_refused(status);
        backlog_bytes_ -= backlog_.front().second;
        backlog_.pop_front();
        continue;
      }
      retry_s_ = retry_s_ <= 0 ? options_.first_retry_s : std::min(8.0, 2 * retry_s_);
      next_retry_ns_ = now + static_cast<platform::TimeNs>(retry_s_ * 1e9);
      return false;
    }
    backlog_bytes_ -= backlog_.front().second;
    backlog_.pop_front();
    ++health_.written_late;
  }
  retry_s_ = 0;
  return true;
}

std::optional<WriterHealth> MapWriter::add(const std::function<platform::Status()>& write_now,
                                           const std::function<Item()>& keep, std::size_t bytes) {
  const bool was_failing = !backlog_.empty();
  if (drain(false)) {
    if (auto status = write_now(); status) {
      health_.pending = 0;
      if (!was_failing) return std::nullopt;
      platform::logger("pipeline")->info("map {}: takes writes again; {} waiting items written", map_->path(),
                                         health_.written_late);
      return report("recovered");
    } else if (refused_for_itself(status)) {
      ++health_.failed_writes;
      health_.message = status.message();
      drop_refused(status);
      return report("refused");
    } else {
      ++health_.failed_writes;
      health_.message = status.message();
      retry_s_ = options_.first_retry_s;
      next_retry_ns_ = platform::now_ns() + static_cast<platform::TimeNs>(retry_s_ * 1e9);
    }
  }
  backlog_.emplace_back(keep(), bytes);
  backlog_bytes_ += bytes;
  std::uint64_t dropped = 0;
  while (backlog_bytes_ > options_.backlog_bytes && backlog_.size() > 1) {
    backlog_bytes_ -= backlog_.front().second;
    backlog_.pop_front();
    ++dropped;
  }
  health_.lost += dropped;
  health_.pending = backlog_.size();
  if (!was_failing) {
    platform::logger("pipeline")
        ->error("map {}: {} (the run goes on; what is not written waits, up to {} KiB, and is written when the "
                "map takes writes again)",
                map_->path(), health_.message, options_.backlog_bytes >> 10);
    return report("failing");
  }
  if (dropped > 0 && !reported_loss_) {
    reported_loss_ = true;
    platform::logger("pipeline")
        ->error("map {}: the backlog is full ({} KiB): the oldest waiting items are dropped, counted in the "
                "summary",
                map_->path(), options_.backlog_bytes >> 10);
    return report("losing");
  }
  return std::nullopt;
}

std::optional<WriterHealth> MapWriter::finish() {
  if (map_ == nullptr) return std::nullopt;
  std::lock_guard lock(mutex_);
  drain(true);
  health_.lost += backlog_.size();
  backlog_.clear();
  backlog_bytes_ = 0;
  health_.pending = 0;
  if (health_.failed_writes == 0) return std::nullopt;
  return report("final");
}

WriterHealth MapWriter::health() const {
  std::lock_guard lock(mutex_);
  return health_;
}

WriterHealth MapWriter::report(std::string state) const {
  WriterHealth h = health_;
  h.state = std::move(state);
  return h;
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
