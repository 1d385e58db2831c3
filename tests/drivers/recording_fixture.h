// A tiny recording built with RecordingWriter for driver tests: two 32x24 cameras (a stereo pair),
// frames at 10 Hz whose pixels encode (camera, index), CCVS at 20 Hz at a constant speed, VDC2 yaw
// rate, and ground truth. Everything is a function of the arguments, so tests can predict it.
#pragma once

#include <string>

#include <opencv2/core.hpp>

#include "drivers/can/odometry/j1939.h"
#include "drivers/recording/recording.h"

namespace retrace::testing {

struct TinyRecordingSpec {
  int frames_per_camera = 5;
  platform::TimeNs frame_period_ns = 100 * platform::kNsPerMs;
  platform::TimeNs start_ns = 1 * platform::kNsPerSecond;
  double speed_mps = 2.0;
  drivers::recording::ImageEncoding encoding = drivers::recording::ImageEncoding::kPng;
};

inline drivers::recording::RecordingInfo tiny_info() {
  using drivers::recording::CameraCalibration;
  drivers::recording::RecordingInfo info;
  info.name = "tiny";
  info.created_by = "driver tests";
  for (int i = 0; i < 2; ++i) {
    CameraCalibration camera;
    camera.name = i == 0 ? "left" : "right";
    camera.width = 32;
    camera.height = 24;
    camera.fx = camera.fy = 20.0;
    camera.cx = 15.5;
    camera.cy = 11.5;
    camera.distortion = {0.01, -0.002, 0, 0, 0};
    // Camera z forward = vehicle x; camera x right = vehicle -y; camera y down = vehicle -z.
    Eigen::Matrix3d R;
    R << 0, 0, 1, -1, 0, 0, 0, -1, 0;
    camera.T_vehicle_cam.q = Eigen::Quaterniond(R);
    camera.T_vehicle_cam.t = Eigen::Vector3d(1.5, i == 0 ? 0.15 : -0.15, 2.0);
    info.cameras.push_back(camera);
  }
  info.stereo.push_back({"left", "right", 0.3});
  info.can_signals.push_back({"wheel_speed", "j1939_ccvs", 0x00, "can0"});
  info.can_signals.push_back({"yaw_rate", "j1939_vdc2", 0x0B, "can0"});
  info.groundtruth_frame = "left";
  return info;
}

// The gray level of frame `index` of camera `camera`.
inline int tiny_pixel(int camera, int index) { return 10 + 100 * camera + 7 * index; }

inline platform::Status write_tiny_recording(const std::string& directory,
                                             const TinyRecordingSpec& spec = {}) {
  auto writer = drivers::recording::RecordingWriter::create(directory, tiny_info(), spec.encoding);
  if (!writer) return writer.error();
  const platform::TimeNs end = spec.start_ns + spec.frames_per_camera * spec.frame_period_ns;
  for (platform::TimeNs t = spec.start_ns - 100 * platform::kNsPerMs; t <= end;
       t += 50 * platform::kNsPerMs) {
    if (auto s = writer->add_can_frame(drivers::j1939::encode_ccvs(t, spec.speed_mps, 0x00)); !s) return s;
    if (auto s = writer->add_can_frame(drivers::j1939::encode_vdc2(t, 0.05, 0x0B)); !s) return s;
  }
  for (int i = 0; i < spec.frames_per_camera; ++i) {
    for (int camera = 0; camera < 2; ++camera) {
      const cv::Mat image(24, 32, CV_8UC3, cv::Scalar::all(tiny_pixel(camera, i)));
      // The right camera's shutter is 1 ms later, so the merged order is left, right, left, ...
      const platform::TimeNs t = spec.start_ns + i * spec.frame_period_ns + camera * platform::kNsPerMs;
      if (auto s = writer->add_frame(camera, t, image); !s) return s;
    }
    platform::Pose pose;
    pose.t = Eigen::Vector3d(spec.speed_mps * 0.1 * i, 0, 0);
    if (auto s = writer->add_groundtruth(spec.start_ns + i * spec.frame_period_ns, pose); !s) return s;
  }
  return writer->finish();
}

}  // namespace retrace::testing
