// `retrace record`: the configured cameras and CAN buses (docs/hardware.md) into a recording v1
// folder (docs/recording-format.md) for bench replay later. One capture thread per camera and per
// bus; frames go through a bounded drop-oldest queue to one writer thread, which encodes JPEG
// (libturbojpeg where built in) and writes frames.csv and can.log as data arrives; recording.yaml
// is written last, on every stop:
//   * the duration is reached, or every camera ended (replay kinds without loop);
//   * the stop flag is raised (SIGINT/SIGTERM in the command);
//   * free disk space under the output falls below min_free_mb (checked once a second);
//   * the writer fails (disk full, I/O error).
// In each case what was written so far is flushed and finished, so Recording::open() reads it, and
// the summary says why the recording stopped.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "drivers/device/open_devices.h"
#include "platform/result.h"

namespace retrace::tools {

struct RecordOptions {
  std::string config;        // vehicle config: [cameras.*], [can.*], [odometry] signals
  std::string out;           // new (or empty) folder
  double duration_s = 0;     // 0: until stopped
  double min_free_mb = 512;  // stop when the output's file system has less free space than this
  int jpeg_quality = 92;
  std::size_t queue_frames = 16;  // frames waiting for the writer before the oldest is dropped
};

struct RecordHooks {
  // Called with the devices the config names, after it is read and before they open: a caller may
  // change a driver's options through its own header (tests set aravis::AravisOptions::on_open to
  // fill Aravis' fake camera with recorded frames).
  std::function<void(drivers::device::DeviceConfig& devices)> devices;
  // Free bytes of the file system holding `directory` (statvfs); tests put a fake here to exercise
  // the disk guard without filling a disk.
  std::function<std::uint64_t(const std::string& directory)> free_bytes;
  // Called once the devices are open and capture runs (tests raise signals from here).
  std::function<void()> on_started;
};

struct CameraRecordStats {
  std::string name;
  std::uint64_t frames = 0;   // written
  std::uint64_t dropped = 0;  // the writer was behind (queue full) or the time did not advance
  std::uint64_t faults = 0;   // failed reads (corrupt frames, timeouts, disconnects)
};

struct BusRecordStats {
  std::string interface;
  std::uint64_t frames = 0;
  std::uint64_t faults = 0;
};

struct RecordSummary {
  std::vector<CameraRecordStats> cameras;
  std::vector<BusRecordStats> buses;
  double distance_m = 0;     // odometry of the recorded CAN frames ([odometry] signals); 0 without
  bool odometry = false;     // whether the config names odometry signals
  double duration_s = 0;     // wall time recorded
  std::string stop_reason;   // "duration reached", "stop requested", "free disk space ...", ...
  std::vector<platform::TimeNs> frame_times;  // of the first camera, as written (tests compare)
};

// Free bytes on the file system of `directory` (statvfs), 0 if it cannot be read.
std::uint64_t free_disk_bytes(const std::string& directory);

// Records until one of the stops above. `stop` may be raised from any thread. Errors before the
// first frame (config, devices, output folder) are returned; later ones stop the recording and
// are reported in stop_reason.
platform::Result<RecordSummary> record(const RecordOptions& options, std::atomic<bool>& stop,
                                       const RecordHooks& hooks = {});

// The summary as the command prints it.
std::string format_summary(const RecordSummary& summary, const std::string& out);

}  // namespace retrace::tools
