// The small parts one pipeline run is made of, each with one job (pipeline.cpp's Run composes them
// and the stepped and threaded runners drive it; docs/architecture.md, threads):
//
//   CameraGapTracker  the keyframe camera's gaps and lost frames (capture thread)
//   EventEmitter      the event sinks behind one mutex (capture writes device events, the sink stage the
//   rest) MapWriter         the map store behind one mutex (match commits keyframes, the sink stage closures)
//   StatsTimer        when the next periodic stats event is due, by sensor time
//
// None of them logs or writes events on its own except where said: they return what happened and
// the caller reports it, so each is testable alone.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "pipeline/events.h"
#include "pipeline/map_store.h"
#include "platform/clock.h"

namespace retrace::pipeline {

// The keyframe camera's reads, as the capture thread sees them: a failed read after a good frame
// opens a gap, the next good frame closes it. Frames the driver lost (a gap in Frame::sequence) that
// were not failed reads are counted as camera drops. Capture thread only, except camera_dropped().
class CameraGapTracker {
 public:
  struct Closed {
    double gap_ms = 0;         // between the good frames either side of the gap (capture clock)
    std::uint64_t errors = 0;  // failed reads during the gap
  };

  // A good frame. Returns the gap it closes, when one was open.
  std::optional<Closed> on_frame(std::uint64_t sequence, platform::TimeNs t_capture_ns);
  // A failed read (counted in frame_errors()). True when it opens a gap.
  bool on_error();

  std::uint64_t frame_errors() const { return frame_errors_; }
  // Any thread (the sink stage's stats events read it while capture runs).
  std::uint64_t camera_dropped() const { return camera_dropped_.load(); }
  bool in_gap() const { return in_gap_; }

 private:
  bool in_gap_ = false;
  std::uint64_t gap_errors_ = 0;
  std::optional<std::uint64_t> last_sequence_;
  std::uint64_t errors_since_frame_ = 0;
  std::uint64_t frame_errors_ = 0;
  std::atomic<std::uint64_t> camera_dropped_{0};
  platform::TimeNs last_good_ns_ = 0;
};

// The run's event sinks: one line to each, from any thread, under one mutex (an EventSink itself
// is single-threaded). The sinks are borrowed (Pipeline owns them).
class EventEmitter {
 public:
  explicit EventEmitter(std::vector<std::unique_ptr<EventSink>>& sinks) : sinks_(sinks) {}
  void write(const std::string& line);
  struct Counts {
    std::uint64_t failures = 0;      // failed writes
    std::uint64_t pending = 0;       // lines still waiting (EventSink::pending)
    std::uint64_t written_late = 0;  // lines written after waiting
    std::uint64_t lost = 0;          // lines dropped
  };
  // Flushes every sink; returns their counts, summed.
  Counts flush();

 private:
  std::vector<std::unique_ptr<EventSink>>& sinks_;
  std::mutex mutex_;
};

// The map store of a run (or none): keyframes from the match thread, loop closures from the sink
// stage, under one mutex (the store itself is single-threaded). A map that stops taking writes (disk
// full, I/O error) must not stop loop closure, and must not forget: what could not be written waits
// in a bounded backlog, in order, and is written when the map takes writes again (each write first
// retries the backlog, at most once per retry interval, which doubles after each failed retry up to
// 8 s); when the backlog is full the oldest item is dropped and counted. An item the map refuses for
// itself (a duplicate keyframe: not the disk's fault) is dropped and counted at once. finish() tries once more;
// what is still waiting then is lost. Each call returns a WriterHealth when the state changed (the
// first failure, the backlog written out, the first item lost) for the caller to report.
class MapWriter {
 public:
  struct Options {
    std::size_t backlog_bytes = 64u << 20;  // ~600 keyframes of the shipped models, a shift's 20 minutes
    double first_retry_s = 0.25;            // 0: retry on every write (tests)
  };
  MapWriter() : MapWriter(Options{}) {}
  explicit MapWriter(const Options& options) : options_(options) {}
  void attach(MapStore& map) { map_ = &map; }
  bool attached() const { return map_ != nullptr; }
  // No-ops without a map.
  std::optional<WriterHealth> add_keyframe(const KeyframeRecord& record);
  std::optional<WriterHealth> add_loop_closure(const LoopClosureEvent& closure);
  // The end of the run: a last try at the backlog. Returns the final state if anything ever failed.
  std::optional<WriterHealth> finish();
  WriterHealth health() const;

 private:
  using Item = std::variant<StoredKeyframe, LoopClosureEvent>;
  // Writes now (when nothing waits and the write succeeds), else keeps keep()'s copy in the
  // backlog; `bytes` is what the copy costs. Mutex held by the caller.
  std::optional<WriterHealth> add(const std::function<platform::Status()>& write_now,
                                  const std::function<Item()>& keep, std::size_t bytes);
  platform::Status write(const Item& item);
  static bool refused_for_itself(const platform::Status& status);
  void drop_refused(const platform::Status& status);  // mutex held
  bool drain(bool force);  // true when the backlog is empty afterwards
  WriterHealth report(std::string state) const;

  Options options_;
  MapStore* map_ = nullptr;
  mutable std::mutex mutex_;
  std::deque<std::pair<Item, std::size_t>> backlog_;  // with each item's bytes
  std::size_t backlog_bytes_ = 0;
  WriterHealth health_ = initial_health();
  static WriterHealth initial_health() {
    WriterHealth h;
    h.writer = "map";
    h.state = "ok";
    return h;
  }
  bool reported_loss_ = false;
  double retry_s_ = 0;
  platform::TimeNs next_retry_ns_ = 0;
};

// Periodic stats events every `interval_s` of sensor time (<= 0: none), counted from the first
// keyframe offered.
class StatsTimer {
 public:
  explicit StatsTimer(double interval_s);
  // True when a stats event is due at `t_ns` (and the next interval starts there).
  bool due(platform::TimeNs t_ns);

 private:
  bool enabled_ = false;
  platform::TimeNs interval_ns_ = 0;
  platform::TimeNs last_ns_ = 0;
};

}  // namespace retrace::pipeline
