// The pipeline: frames and odometry in, keyframe and loop-closure events out (docs/architecture.md,
// data flow and threads).
//
//   capture (thread) ─▶ keyframe selection ─▶ [queue] ─▶ encode ─▶ [queue] ─▶ match ─▶ [queue] ─▶ regress +
//   sinks CAN (one thread per bus) ─▶ OdometrySource ─┘ (distance at each frame's sensor time)
//
// Two ways to run the same stages (stages.h):
//   - threaded: one worker per stage, joined by BoundedQueues whose policy comes from the config
//     (drop-oldest live, backpressure when replaying as fast as possible, so nothing is lost and two
//     runs give identical events);
//   - stepped: everything on the calling thread, CAN and frames merged in time order; for tests.
// The configured camera (`pipeline.camera`, the rig's left one) makes the keyframes: the place and
// pose models take one image. Its rectified stereo partner (RunInputs::stereo), when the rig has
// one, is read beside it; the frame nearest each keyframe's time gives the keyframe the 3-D points
// that geometric verification needs (verification.h).
//
// Thread-safety: run() once at a time; request_stop() from any thread (a signal handler's thread).
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "drivers/camera/camera.h"
#include "drivers/can/can_bus.h"
#include "drivers/recording/recording.h"
#include "models/model_file.h"
#include "pipeline/events.h"
#include "pipeline/pipeline_config.h"
#include "pipeline/verification.h"
#include "platform/bounded_queue.h"
#include "platform/result.h"
#include "platform/telemetry.h"

namespace retrace::pipeline {

struct RunInputs {
  std::vector<drivers::Camera*> cameras;                        // indexed like pipeline.camera
  std::vector<std::pair<std::string, drivers::CanBus*>> buses;  // interface name, bus
  std::vector<drivers::recording::CanSignal> signals;           // which CAN signals are odometry
  bool as_fast_as_possible = false;                             // replay --fast: backpressure
  std::string name;                                             // session name for the map
  std::string trace_file;                                       // Chrome trace-event JSON ("" = none)
  // Keep every keyframe reference and loop closure in RunSummary (a replay's report checks each
  // against ground truth). A live run of unbounded length keeps only the counts: about 1.3 KB a
  // keyframe on the stress run, the only memory besides the database that grew with the run.
  bool keep_records = true;
  // The keyframe camera's calibration, which verification needs (absent: no verification).
  std::optional<PinholeCamera> camera_model;
  // Every calibrated camera of the rig, by RunInputs::cameras index: what verification and the
  // vehicle-frame poses of a rig (pipeline.cameras) need. Empty: the keyframe camera alone.
  std::vector<RigCamera> rig;
  // The vehicle's up axis in the keyframe camera's coordinates (models::up_in_camera): the axis of
  // the half turn between opposite views. Default: a level camera (camera y points down).
  Eigen::Vector3d up_cam = -Eigen::Vector3d::UnitY();
  // The keyframe camera's rectified stereo partner: its index in `cameras` and the baseline. -1: none.
  int stereo_partner = -1;
  double stereo_baseline_m = 0;
  // A partner frame pairs with a keyframe when their sensor times differ by at most this.
  platform::TimeNs stereo_max_skew_ns = 2 * platform::kNsPerMs;
  // The undistortion wrappers that undistort_fisheye_cameras() put in `cameras` (they borrow the
  // cameras they wrap, which must outlive them).
  std::vector<std::shared_ptr<drivers::Camera>> undistorted;
};

// Puts the undistortion step (drivers/camera/undistortion.h) between each fisheye camera and the
// pipeline. With lens.mode "pinhole", inputs.cameras[i] becomes an UndistortedCamera and
// info.cameras[i] its virtual pinhole calibration, so what follows (use_recording_rig, the models,
// verification) sees a pinhole camera; with "none" both stay as they are. `info.cameras` is indexed
// like inputs.cameras. Logs each camera it changes.
platform::Status undistort_fisheye_cameras(const drivers::UndistortOptions& lens,
                                           drivers::recording::RecordingInfo& info, RunInputs& inputs);

// Fills RunInputs' camera model and stereo partner from a recording's calibration: the keyframe
// camera `camera` and the partner its stereo pair names, when the pair is rectified (the same
// intrinsics, no distortion, the partner displaced along x only). Fisheye cameras (left as they
// are by undistort_fisheye_cameras) have no camera model: their views are not verified. Returns
// why there is no partner, or "" when there is one.
std::string use_recording_rig(const drivers::recording::RecordingInfo& info, int camera, RunInputs& inputs);

// The same for a live run from a rig calibration file in recording.yaml's format
// (PipelineOptions::rig): `names` are the live cameras' names, in RunInputs::cameras order, and
// each must have an entry in the file (matched by name). Errors name the file and what is wrong.
// Returns why there is no stereo partner, or "".
// Fisheye cameras go through undistort_fisheye_cameras(lens) first.
platform::Result<std::string> use_rig_file(const std::string& path, const std::vector<std::string>& names,
                                           int camera, const drivers::UndistortOptions& lens,
                                           RunInputs& inputs);

enum class RunMode { kThreaded, kStepped };

// How often the sink stage samples resident memory: reading /proc costs a few microseconds, so
// every keyframe would do, but a sample every few keyframes is plenty for a slope.
constexpr std::uint64_t kMemorySampleKeyframes = 10;

// What a camera read alongside the keyframe camera (its stereo partner, a rig's other keyframe
// cameras) went through in a run.
struct RigCameraCounts {
  int camera = -1;                      // RunInputs::cameras index
  std::string name;                     // Camera::name()
  std::uint64_t frame_errors = 0;       // failed reads
  std::uint64_t camera_dropped = 0;     // frames the driver lost (sequence gaps, not failed reads)
  std::uint64_t keyframes_without = 0;  // keyframes its frame was missing from (gap, skew)
};

// One stage queue of a threaded run, at its end (the tools print it: tools/retrace/pipeline_setup.h).
struct QueueStats {
  std::string name;  // the stage it feeds: "encode", "match", "regress"
  std::size_t capacity = 0;
  platform::QueuePolicy policy = platform::QueuePolicy::kBlock;
  std::size_t high_water = 0;  // most items it held at once
  std::uint64_t dropped = 0;   // items the drop-oldest policy let go
};

struct RunSummary {
  std::uint32_t session = 0;
  std::uint64_t frames = 0;               // frames read from the keyframe camera
  std::uint64_t frame_errors = 0;         // unreadable frames, skipped
  std::uint64_t device_gaps =
      0;  // camera gaps ("device" events) of every camera, each reported lost and back
  std::uint64_t odometry_unavailable = 0; // frames without odometry (stale or absent), not keyframes
  std::uint64_t keyframes = 0;            // keyframes selected
  std::uint64_t encode_errors = 0;        // keyframes the models failed on, skipped
  std::uint64_t dropped = 0;              // items dropped by drop-oldest queues
  std::uint64_t camera_dropped = 0;       // frames the camera lost (gaps in Frame::sequence not due to errors)
  std::uint64_t deadline_misses = 0;      // events later than latency_budget_ms after capture
  std::uint64_t sink_failures = 0;
  std::uint64_t map_failures = 0;         // failed writes to the map (each retry of a waiting item counts)
  std::uint64_t map_written_late = 0;     // keyframes and closures written after waiting in the backlog
  std::uint64_t map_lost = 0;             // keyframes and closures never stored (backlog full, or the run ended)
  std::uint64_t events_written_late = 0;  // event lines written to the events file after waiting
  std::uint64_t events_lost = 0;          // event lines the events file never got
  // Whether anything a writer should have kept was lost: `retrace replay`, `record` and `bench`
  // exit non-zero then (docs/deployment.md, "A full or failing disk").
  bool lost_anything() const { return map_lost > 0 || events_lost > 0; }
  std::uint64_t preloaded_keyframes = 0;  // from earlier sessions in the map
  std::string engines;                    // which inference engines ran, and on which ISA (describe_engines)
  double distance_m = 0;
  std::vector<RigCameraCounts> rig_cameras;     // the stereo partner, then pipeline.cameras after the first
  std::vector<KeyframeRef> keyframe_refs;       // every encoded keyframe, in order (RunInputs::keep_records)
  std::vector<LoopClosureEvent> closures;       // every settled candidate, in order (RunInputs::keep_records)
  std::uint64_t keyframes_emitted = 0;          // counted whether or not records are kept
  std::uint64_t closures_accepted = 0;
  std::uint64_t closures_rejected = 0;
  // Accepted closures by Direction (kUnknown, kSame, kOpposite), counted whether or not records are kept.
  std::array<std::uint64_t, 3> closures_accepted_by_direction{};
  platform::LatencyReport latency;              // per stage and capture_to_event, queues
  // Resident memory sampled at the start, every kMemorySampleKeyframes keyframes and at the end
  // (count: keyframes emitted), and what the keyframe database needs per keyframe, so a run's
  // growth per keyframe can be read against the database's own.
  platform::MemoryReport memory;
  std::size_t database_bytes_per_keyframe = 0;
  std::vector<QueueStats> queues;  // threaded runs: encode, match, regress

  // From the counters above, so a run that keeps no records (a live one) reports them too.
  std::uint64_t accepted(Direction direction) const;
  std::uint64_t rejected() const { return closures_rejected; }
};

// How far a run has got, readable from any thread while it runs (a service watchdog, a status line).
struct Progress {
  std::uint64_t frames = 0;             // frames read from the keyframe camera
  std::uint64_t keyframes_selected = 0; // keyframes that entered encode
  std::uint64_t keyframes_settled = 0;  // of those, the ones that left the pipeline (emitted, failed, dropped)
  std::uint64_t device_gaps = 0;        // camera gaps reported ("device" events with status "lost")
  std::uint64_t map_pending = 0;        // map items waiting for a failing disk to take writes again
  std::uint64_t map_lost = 0;           // map items lost so far (docs/deployment.md, "A full or failing disk")
};

// True when the pipeline moved between two snapshots taken a watchdog period apart: frames keep
// coming, and every keyframe selected before `before` has left by `now` (so a stage that hangs is
// noticed even while capture, dropping the oldest items, carries on).
bool made_progress(const Progress& before, const Progress& now);

class Pipeline {
 public:
  // Loads the models (and the map, when configured), makes the engines and opens the event sinks
  // named in `options`. Errors name the file and what is wrong.
  static platform::Result<std::unique_ptr<Pipeline>> create(PipelineOptions options);
  ~Pipeline();

  // Adds a sink besides the configured ones (tests, the demo's in-memory copy).
  void add_sink(std::unique_ptr<EventSink> sink);

  // Runs until every input ends (replay) or request_stop().
  platform::Result<RunSummary> run(const RunInputs& inputs, RunMode mode);
  void request_stop() { stop_.store(true); }
  // Thread-safe; zeros until run() starts.
  Progress progress() const;

  const PipelineOptions& options() const { return options_; }
  std::string describe_engines() const;

 private:
  struct Impl;
  explicit Pipeline(PipelineOptions options);

  PipelineOptions options_;
  std::unique_ptr<Impl> impl_;
  std::atomic<bool> stop_{false};
};

}  // namespace retrace::pipeline
