// The pipeline's configuration: one TOML file per vehicle (docs/configuration.md). Every section
// maps to one module's options struct with in-class defaults; unknown keys and out-of-range values
// are errors naming file, line and key. Paths in the file are relative to the file's folder.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "drivers/camera/undistortion.h"
#include "drivers/can/odometry/signals.h"
#include "models/engine.h"
#include "pipeline/confidence_sharing.h"
#include "pipeline/keyframe_selector.h"
#include "pipeline/verification.h"
#include "platform/bounded_queue.h"
#include "platform/realtime.h"
#include "platform/result.h"

namespace retrace::pipeline {

struct MatchOptions {
  double exclude_recent_m = 30.0;  // travel of the current session the search skips
  int min_database = 10;           // keyframes the database needs before matching starts
};

struct ModelOptions {
  std::string place;               // place-recognition model file (required)
  std::string pose;                // siamese pose regressor (optional: no relative poses without it)
  models::EngineOptions engine;
};

struct EventOptions {
  std::string file;                // JSON lines appended here ("" = none)
  bool to_stdout = false;          // key "stdout"
  std::string udp;                 // "host:port" ("" = none), as written in the config
  std::string udp_host;            // its two parts, checked when the config is read
  int udp_port = 0;
  double stats_interval_s = 5.0;   // a stats event every so often of sensor time (0 = only at the end)
  bool keyframes = true;           // emit keyframe events
};

// How the stages' queues behave when full. kAuto: backpressure when replaying as fast as possible
// (nothing lost, reproducible), drop-oldest otherwise (live cameras stay current).
enum class QueueMode { kAuto, kBlock, kDropOldest };

struct PipelineOptions {
  int camera = 0;                  // which camera's frames become keyframes (the rig's left one)
  // The rig's keyframe cameras (pipeline.cameras): `camera` first, then the cameras whose frames at
  // each keyframe's time are further views of it (a rear camera, docs/rigs.md). Default: {camera}.
  std::vector<int> cameras;
  double latency_budget_ms = 100;  // capture -> event deadline; misses are counted
  int queue_capacity = 4;
  QueueMode queue_mode = QueueMode::kAuto;
  std::string map;                 // SQLite map file ("" = no map)
  std::string session_name;        // stored with the session in the map ("" = the input's name)
  // The rig's calibration for a live run: a file in recording.yaml's format (cameras with
  // intrinsics and T_vehicle_cam, stereo pairs; docs/recording-format.md) whose cameras are named
  // as the [cameras.<name>] sections. Verification needs it (docs/verification.md); "" = none.
  // A replay takes the recording's own calibration.
  std::string rig;

  // [lens]: the undistortion step between fisheye cameras and the pipeline (drivers/camera/undistortion.h).
  drivers::UndistortOptions lens;

  KeyframeOptions keyframes;
  MatchOptions match;
  ConfidenceOptions confidence;
  VerificationOptions verification;
  ModelOptions models;
  EventOptions events;
  // Stale timeout and, on a vehicle, which CAN signals are odometry (replay takes the recording's
  // signals when none are configured).
  drivers::odometry::OdometryConfig odometry;
  // [realtime]: memory locked, threads pinned and at a SCHED_FIFO priority; off by default.
  platform::RealtimeOptions realtime;
};

// Reads a config file. Relative paths (models, map, event file) are resolved against its folder.
platform::Result<PipelineOptions> load_pipeline_config(const std::string& path);
// Same from text (tests); relative paths are resolved against `base_dir`.
platform::Result<PipelineOptions> parse_pipeline_config(std::string_view text, const std::string& source,
                                                        const std::string& base_dir);

// Resolves the queue policy for a run.
platform::QueuePolicy queue_policy(QueueMode mode, bool as_fast_as_possible);

// One line per section, for the log at start.
std::string describe(const PipelineOptions& options);

}  // namespace retrace::pipeline
