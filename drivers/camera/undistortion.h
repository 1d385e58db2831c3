// The undistortion step of a wide-lens camera: a fisheye (equidistant) image remapped to a virtual
// pinhole camera before anything else sees it, so the place and pose models, PnP, stereo and the
// road-surface check all work with the pinhole model they were written for (docs/rigs.md,
// "Wide and fisheye lenses"). A pinhole cannot show 180 degrees, so the virtual camera keeps a
// chosen field of view of the centre: the crop.
//
// UndistortedCamera wraps any Camera (a live driver or a replay) and remaps every frame it reads
// into a buffer of its own pool. Thread-safety: as the wrapped camera's read() (one reader).
#pragma once

#include <memory>
#include <string>

#include <opencv2/core/mat.hpp>

#include "drivers/camera/camera.h"
#include "drivers/recording/recording.h"
#include "platform/buffer_pool.h"
#include "platform/result.h"

namespace retrace::drivers {

// The bounds of UndistortOptions, which the config, the CLI and Undistorter::create all check.
inline constexpr double kMinPinholeHfovDeg = 10.0;
inline constexpr double kMaxPinholeHfovDeg = 170.0;  // a pinhole camera cannot see 180 degrees
inline constexpr int kMaxPinholeSidePx = 8192;

struct UndistortOptions {
  // "pinhole": fisheye cameras are remapped to a virtual pinhole camera; "none": they are used as
  // they are (their views are encoded, never geometrically verified).
  std::string mode = "pinhole";
  double hfov_deg = 120.0;  // the virtual pinhole camera's horizontal field of view
  int width = 0;            // its size; 0: the fisheye image's
  int height = 0;
};

bool is_fisheye(const recording::CameraCalibration& camera);

// The horizontal field of view across the image width, radians, of either lens model (the
// equidistant one's distortion coefficients included).
double horizontal_fov_rad(const recording::CameraCalibration& camera);

// Remaps images of one fisheye camera to its virtual pinhole camera.
class Undistorter {
 public:
  // Errors name the option that is out of range, or say the camera is not a fisheye.
  static platform::Result<Undistorter> create(const recording::CameraCalibration& fisheye,
                                              const UndistortOptions& options);
  // The virtual pinhole camera: the fisheye's name and T_vehicle_cam, zero radtan distortion.
  const recording::CameraCalibration& pinhole() const { return pinhole_; }
  const recording::CameraCalibration& fisheye() const { return fisheye_; }
  // `in` is the fisheye image (any type cv::remap takes); `out` becomes the pinhole image.
  void apply(const cv::Mat& in, cv::Mat& out) const;

 private:
  recording::CameraCalibration fisheye_, pinhole_;
  cv::Mat map_xy_, map_fraction_;  // cv::remap's fixed-point maps (CV_16SC2, CV_16UC1)
};

class UndistortedCamera final : public Camera {
 public:
  // `inner` is borrowed and must outlive this camera; its frames must have the fisheye's size.
  UndistortedCamera(Camera& inner, Undistorter undistorter, std::size_t pool_buffers = 8);

  std::string name() const override { return inner_.name(); }
  int width() const override { return undistorter_.pinhole().width; }
  int height() const override { return undistorter_.pinhole().height; }
  PixelFormat format() const override { return inner_.format(); }
  // Waits for a free buffer of its own first (so a slow consumer holds the wrapped camera back, as
  // it would without the wrapper), then reads, remaps and releases the wrapped camera's frame.
  ReadResult read(Frame& frame, platform::TimeNs timeout_ns) override;

 private:
  Camera& inner_;
  Undistorter undistorter_;
  platform::BufferPool pool_;
  Frame raw_;
};

}  // namespace retrace::drivers
