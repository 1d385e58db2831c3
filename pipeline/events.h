// The events the pipeline emits, one JSON object per line (schema: docs/events.md), and the sinks
// that carry them: a file, stdout, and UDP datagrams. Field names are an interface users script
// against; add fields, never rename them.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "pipeline/confidence_sharing.h"
#include "platform/clock.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::pipeline {

struct KeyframeRef {
  std::uint64_t keyframe = 0;
  platform::TimeNs t_ns = 0;
  double s_m = 0;
  std::uint32_t session = 0;
  int camera = 0;  // which camera of the rig took this view of the keyframe (docs/rigs.md)
  // The vehicle's dead-reckoned heading at the keyframe (odometry's integrated yaw rate, radians, in
  // its session's own frame); absent without a yaw-rate signal and for keyframes from the map. Not
  // in the events: the verification's heading check uses it (verification.h).
  std::optional<double> odometry_yaw_rad{};
};

// How a candidate was checked beyond its score (docs/verification.md).
struct ClosureVerification {
  std::string method = "none";  // "pnp" (same-view geometry), "sequence" (opposite views), "none"
  int matches = 0;              // pnp: descriptor matches to the keyframe's 3-D points
  int inliers = 0;              // pnp: RANSAC inliers after refinement
  double sequence_m = 0;        // sequence: query travel of the receding run of matches
  int sequence_matches = 0;     // sequence: candidates in that run
};

struct LoopClosureEvent {
  KeyframeRef query;
  KeyframeRef match;
  double score = 0;
  Direction direction =
      Direction::kUnknown;  // how the vehicle drove the two times (JSON also vehicle_direction)
  // Whether the two views face the same way ("view_direction", "view"): for a one-camera rig the
  // same as `direction`; a rear view now and a front view then face the same way on an opposite
  // pass. kUnknown: as `direction`.
  Direction view = Direction::kUnknown;
  bool accepted = false;
  std::string reason;
  std::optional<platform::Pose> relative_pose;  // T_match_query, present for accepted matches
  // The same closure between the two vehicle poses, T_vehicle(match)⁻¹ · T_vehicle(query): the
  // camera extrinsics composed in. Present with relative_pose when the rig is calibrated.
  std::optional<platform::Pose> relative_pose_vehicle{};
  std::string pose_source;  // "pnp", "ground", "structure", "regressor", or "" (none)
  ClosureVerification verification;
  std::map<std::string, double> latency_ms;     // per stage, plus "total"
};

struct KeyframeEvent {
  KeyframeRef keyframe;
  int camera = 0;
  std::map<std::string, double> latency_ms;
  std::vector<int> views{};  // the rig's other cameras whose views the keyframe has (pipeline.cameras)
};

struct StatsEvent {
  platform::TimeNs t_ns = 0;
  std::uint64_t frames = 0;
  std::uint64_t keyframes = 0;
  std::uint64_t dropped = 0;          // keyframes dropped by drop-oldest queues
  std::uint64_t camera_dropped = 0;   // frames the camera lost before the pipeline saw them (sequence gaps)
  std::uint64_t deadline_misses = 0;
  std::uint64_t loop_closures_accepted = 0;
  std::uint64_t loop_closures_rejected = 0;
};

// A camera stopped delivering frames (unplugged, hung, a corrupt or unreadable frame) or came back.
// The pipeline reports each gap twice: "lost" at the first failed read after a good frame, "back" at
// the first good frame after it, with how long the gap lasted and how many reads failed meanwhile.
struct DeviceEvent {
  platform::TimeNs t_ns = 0;  // "lost": when the failed read returned; "back": the good frame's capture time
  std::string device;         // Camera::name(): "aravis:Fake_1", "v4l2:/dev/video0"; a model file: "model:place"
  int camera = 0;             // -1 for a model file
  std::string status;         // "lost" or "back"; a model file: "changed"
  std::string message;        // the driver's reason ("lost"), what happened to the file ("changed")
  double gap_ms = 0;          // "back": since the last good frame before the gap
  std::uint64_t errors = 0;   // "back": failed reads during the gap
};

// What a writer that failed (the map, the events file) has kept and lost (docs/deployment.md, "A
// full or failing disk"): the "health" event, and the run summary's lines.
struct WriterHealth {
  std::string writer;             // "map", or the events file's path
  // "failing": writes fail and wait; "recovered": all written; "losing": the backlog drops its
  // oldest; "refused": the map refused an item for itself (dropped); "final": the end of the run
  std::string state;
  std::uint64_t failed_writes = 0;  // attempts that failed (each retry counts)
  std::uint64_t pending = 0;        // items waiting in the backlog
  std::uint64_t written_late = 0;   // items written from the backlog after a failure
  std::uint64_t lost = 0;           // items dropped: the backlog overflowed, or the run ended first
  std::string message;              // the last failure's reason
};

// One line of JSON each, without the newline.
std::string to_json_line(const LoopClosureEvent& event);
std::string to_json_line(const KeyframeEvent& event);
std::string to_json_line(const StatsEvent& event);
std::string to_json_line(const DeviceEvent& event);
std::string to_json_line(const WriterHealth& event);

// Receives event lines. A sink never blocks the pipeline for long: failures are counted, and the
// first one is logged.
//
// Thread-safety: write() may be called from one thread at a time. The pipeline writes its sinks from
// two threads under one mutex (pipeline.cpp, Run::write): the capture thread writes the "device"
// events, the regress+sinks thread everything else.
class EventSink {
 public:
  virtual ~EventSink() = default;
  virtual void write(std::string_view line) = 0;
  virtual void flush() {}
  std::uint64_t failures() const { return failures_; }
  // A sink that keeps what it could not write (the events file): lines waiting now, lines written
  // after waiting, lines dropped. 0 for sinks that drop at once (UDP) or never fail (stdout).
  virtual std::uint64_t pending() const { return 0; }
  virtual std::uint64_t written_late() const { return 0; }
  virtual std::uint64_t lost() const { return 0; }

 protected:
  void count_failure(std::string_view what);

 private:
  std::uint64_t failures_ = 0;
};

// Appends lines to a file (created if absent), each with one write(2) so a crash loses at most the
// line being written. Lines a failing disk refuses wait in a backlog of up to `backlog_bytes` and
// are written, in order, when it takes writes again (docs/deployment.md, "A full or failing disk").
platform::Result<std::unique_ptr<EventSink>> open_file_sink(const std::string& path,
                                                            std::size_t backlog_bytes = 16u << 20);
std::unique_ptr<EventSink> make_stdout_sink();
// One datagram per event to host:port (IPv4 or IPv6 literal, or a name resolved once at start).
// Sends never block: a full socket buffer or an unreachable peer drops the event and counts it.
platform::Result<std::unique_ptr<EventSink>> open_udp_sink(const std::string& host, int port);

}  // namespace retrace::pipeline
