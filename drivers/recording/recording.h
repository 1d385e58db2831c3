// Recording format v1 (docs/recording-format.md): what `retrace record` and `retrace synth` write and
// the replay drivers, `retrace mine` and `retrace eval` read.
//
//   DIR/recording.yaml    format version, cameras (intrinsics, distortion, T_vehicle_cam), stereo
//                         pairs, the CAN odometry signals, which frame groundtruth.tum describes
//   DIR/<camera>/NNNNNN.png|jpg   one folder of images per camera
//   DIR/frames.csv        header "timestamp_ns,camera,file"; file relative to DIR
//   DIR/can.log           can-utils `candump -l` lines
//   DIR/groundtruth.tum   optional; "t tx ty tz qx qy qz qw", t in seconds, T_world_cam of the
//                         camera named by groundtruth.frame (default: the first camera, the left)
//
// Recording::open() validates everything up front and reports the first problem with file, line and
// field, so a replay never stops half way on a broken file (images are checked for existence at open
// and decoded when read).
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "drivers/can/bit_field.h"
#include "drivers/can/can_bus.h"
#include "platform/clock.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::drivers::recording {

constexpr int kFormatVersion = 1;

struct CameraCalibration {
  std::string name;                 // also the image folder's name
  int width = 0;
  int height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;  // pixels; (0,0) is the centre of the top-left pixel
  // "radtan": OpenCV's plumb-bob, distortion = k1 k2 p1 p2 k3 (cv::projectPoints).
  // "equidistant": a fisheye lens as cv::fisheye models it, distortion = k1 k2 k3 k4 with
  // theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8) and r = fx * theta_d.
  std::string distortion_model = "radtan";
  std::vector<double> distortion = {0, 0, 0, 0, 0};
  platform::Pose T_vehicle_cam;     // camera frame: x right, y down, z forward (OpenCV)
};

struct StereoPair {
  std::string left;
  std::string right;
  double baseline_m = 0;  // |t| of T_left_right, stated for users; checked against the extrinsics
};

// Which CAN signals carry odometry. `kind` is "j1939_ccvs" (wheel speed) and "j1939_vdc2" (yaw rate)
// in v1; later issues add DBC signals and wheel-pulse counters.
struct CanSignal {
  std::string role;          // "wheel_speed" or "yaw_rate"
  std::string kind;          // "j1939_ccvs", "j1939_vdc2"
  std::uint8_t source_address = 0;
  std::string interface = "can0";
  // Kinds "linear" (a scaled bit field, e.g. from a DBC file) and "pulse_counter" (a wrapping count
  // of wheel pulses in a bit field) come from the vehicle config (drivers/can/odometry/signals.h);
  // recording.yaml stores only the J1939 kinds, which use none of these.
  CanBitField field{};
  double si_per_unit = 1.0;     // linear: decoded value -> m/s (wheel_speed) or rad/s (yaw_rate)
  double pulses_per_metre = 0;  // pulse_counter
};

struct RecordingInfo {
  int format_version = kFormatVersion;
  std::string name;
  std::string created_by;    // free text: "retrace synth --preset forest-small --seed 7"
  std::vector<CameraCalibration> cameras;
  std::vector<StereoPair> stereo;
  std::vector<CanSignal> can_signals;
  std::string groundtruth_frame;  // camera name whose T_world_cam groundtruth.tum holds
};

struct FrameEntry {
  platform::TimeNs t_ns = 0;
  int camera = 0;            // index into RecordingInfo::cameras
  std::string file;          // relative to the recording folder
  int line = 0;              // line in frames.csv, for messages
};

class Recording {
 public:
  // Reads and validates recording.yaml, frames.csv, can.log and groundtruth.tum (if present).
  static platform::Result<Recording> open(const std::string& directory);

  const std::string& directory() const { return directory_; }
  const RecordingInfo& info() const { return info_; }
  // All frames of all cameras, ordered by time (stable: file order among equal times).
  const std::vector<FrameEntry>& frames() const { return frames_; }
  const std::vector<CanFrame>& can_frames() const { return can_frames_; }
  // The interface each CAN frame was logged on: can_interfaces()[can_frame_interface()[i]] is the
  // name of can_frames()[i]'s interface ("can0"). Interfaces in order of first appearance.
  const std::vector<std::string>& can_interfaces() const { return can_interfaces_; }
  const std::vector<std::uint16_t>& can_frame_interface() const { return can_frame_interface_; }
  bool has_groundtruth() const { return !groundtruth_.empty(); }
  // T_world_cam of info().groundtruth_frame.
  const platform::Trajectory& groundtruth() const { return groundtruth_; }
  int camera_index(const std::string& name) const;  // -1 if absent

  // Decodes one frame's image (BGR, 8-bit). Errors name the file.
  platform::Result<cv::Mat> load_image(const FrameEntry& entry) const;

 private:
  std::string directory_;
  RecordingInfo info_;
  std::vector<FrameEntry> frames_;
  std::vector<CanFrame> can_frames_;
  std::vector<std::string> can_interfaces_;
  std::vector<std::uint16_t> can_frame_interface_;
  platform::Trajectory groundtruth_;
};

// The parsers open() uses, exposed on text so they can be tested and fuzzed without files. `source`
// is the file name used in messages ("DIR/frames.csv").
//
// recording.yaml: every field checked for type and range; unknown keys are errors, so a typo never
// silently falls back to a default. Errors read "<source>:<line>: field '<path>': expected ...".
platform::Result<RecordingInfo> parse_recording_yaml(std::string_view text, const std::string& source);
// frames.csv: header, 3 columns, integer timestamps >= 0, known camera names, relative file paths
// without "..", strictly increasing time per camera. Returns the entries ordered by time (stable).
// Image files are not looked at here; open() checks that they exist.
platform::Result<std::vector<FrameEntry>> parse_frames_csv(std::string_view text, const std::string& source,
                                                           const std::vector<CameraCalibration>& cameras);
// groundtruth.tum: "t tx ty tz qx qy qz qw" (t in seconds, decimal), '#' comments and blank lines
// allowed, times strictly increasing, quaternions of non-zero norm (normalised on reading).
platform::Result<platform::Trajectory> parse_tum(std::string_view text, const std::string& source);

// recording.yaml text for `info` (what the writer writes); parse_recording_yaml() reads it back.
std::string format_recording_yaml(const RecordingInfo& info);
// One groundtruth.tum line (no line ending): t with 9 decimals, so nanoseconds survive.
std::string format_tum_line(platform::TimeNs t_ns, const platform::Pose& T_world_cam);

enum class ImageEncoding { kPng, kJpeg };

// Writes a recording. Files are written as data arrives; finish() writes the indexes' last lines and
// closes everything. A writer destroyed without finish() leaves a recording that open() rejects.
class RecordingWriter {
 public:
  static platform::Result<RecordingWriter> create(const std::string& directory, const RecordingInfo& info,
                                                  ImageEncoding encoding = ImageEncoding::kPng,
                                                  int jpeg_quality = 92);
  RecordingWriter(RecordingWriter&&) noexcept;
  RecordingWriter& operator=(RecordingWriter&&) noexcept;
  ~RecordingWriter();

  // Encodes and writes an image (BGR or gray, 8-bit); frames of one camera must come in time order.
  platform::Status add_frame(int camera, platform::TimeNs t_ns, const cv::Mat& image);
  platform::Status add_can_frame(const CanFrame& frame, const std::string& interface = "can0");
  platform::Status add_groundtruth(platform::TimeNs t_ns, const platform::Pose& T_world_cam);
  platform::Status finish();

 private:
  struct State;
  explicit RecordingWriter(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace retrace::drivers::recording
