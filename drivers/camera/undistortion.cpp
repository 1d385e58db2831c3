#include "drivers/camera/undistortion.h"

#include <cmath>
#include <numbers>

#include <fmt/format.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace retrace::drivers {

using platform::make_error;
using recording::CameraCalibration;

bool is_fisheye(const CameraCalibration& camera) { return camera.distortion_model == "equidistant"; }

namespace {

// The angle from the optical axis whose distorted angle is theta_d (cv::fisheye's polynomial),
// by Newton's method from theta = theta_d; the polynomial is monotonic over a lens's field.
double undistorted_angle(const std::vector<double>& k, double theta_d) {
  double theta = theta_d;
  for (int i = 0; i < 20; ++i) {
    const double t2 = theta * theta;
    const double poly = 1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])));
    const double derivative = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])));
    const double step = (theta * poly - theta_d) / derivative;
    theta -= step;
    if (std::abs(step) < 1e-12) break;
  }
  return theta;
}

}  // namespace

double horizontal_fov_rad(const CameraCalibration& camera) {
  const double half_width_px = camera.width / 2.0;
  if (!is_fisheye(camera)) return 2.0 * std::atan(half_width_px / camera.fx);
  return 2.0 * undistorted_angle(camera.distortion, half_width_px / camera.fx);
}

platform::Result<Undistorter> Undistorter::create(const CameraCalibration& fisheye,
                                                  const UndistortOptions& options) {
  if (!is_fisheye(fisheye)) {
    return make_error("camera '{}': distortion_model '{}' is not a fisheye ('equidistant')", fisheye.name,
                      fisheye.distortion_model);
  }
  if (fisheye.distortion.size() != 4) {
    return make_error("camera '{}': an equidistant lens has 4 distortion coefficients, not {}", fisheye.name,
                      fisheye.distortion.size());
  }
  if (!(options.hfov_deg >= kMinPinholeHfovDeg && options.hfov_deg <= kMaxPinholeHfovDeg)) {
    return make_error("lens.hfov_deg: expected {}..{} degrees (a pinhole camera cannot see 180), got {}",
                      kMinPinholeHfovDeg, kMaxPinholeHfovDeg, options.hfov_deg);
  }
  if (options.width < 0 || options.height < 0 || options.width > kMaxPinholeSidePx ||
      options.height > kMaxPinholeSidePx) {
    return make_error("lens.width/height: expected 0 (the fisheye image's size) or 1..{}, got {}x{}",
                      kMaxPinholeSidePx, options.width, options.height);
  }
  Undistorter u;
  u.fisheye_ = fisheye;
  CameraCalibration& p = u.pinhole_;
  p.name = fisheye.name;
  p.T_vehicle_cam = fisheye.T_vehicle_cam;
  p.width = options.width > 0 ? options.width : fisheye.width;
  p.height = options.height > 0 ? options.height : fisheye.height;
  p.fx = p.fy = (p.width / 2.0) / std::tan(options.hfov_deg * std::numbers::pi / 360.0);
  p.cx = (p.width - 1) / 2.0;
  p.cy = (p.height - 1) / 2.0;
  p.distortion_model = "radtan";
  p.distortion = {0, 0, 0, 0, 0};

  const cv::Matx33d K(fisheye.fx, 0, fisheye.cx, 0, fisheye.fy, fisheye.cy, 0, 0, 1);
  const cv::Matx33d K_new(p.fx, 0, p.cx, 0, p.fy, p.cy, 0, 0, 1);
  const cv::Vec4d D(fisheye.distortion[0], fisheye.distortion[1], fisheye.distortion[2],
                    fisheye.distortion[3]);
  cv::fisheye::initUndistortRectifyMap(K, D, cv::Matx33d::eye(), K_new, cv::Size(p.width, p.height), CV_16SC2,
                                       u.map_xy_, u.map_fraction_);
  return u;
}

void Undistorter::apply(const cv::Mat& in, cv::Mat& out) const {
  cv::remap(in, out, map_xy_, map_fraction_, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
}

UndistortedCamera::UndistortedCamera(Camera& inner, Undistorter undistorter, std::size_t pool_buffers)
    : inner_(inner),
      undistorter_(std::move(undistorter)),
      pool_(pool_buffers, static_cast<std::size_t>(undistorter_.pinhole().width) *
                              undistorter_.pinhole().height * bytes_per_pixel(inner.format())) {}

ReadResult UndistortedCamera::read(Frame& frame, platform::TimeNs timeout_ns) {
  platform::PooledBuffer out = pool_.acquire();
  const platform::TimeNs wait_start = platform::now_ns();
  while (!out) {
    if (timeout_ns >= 0 && platform::now_ns() - wait_start >= timeout_ns) return {ReadStatus::kTimeout, {}};
    platform::sleep_until_ns(platform::now_ns() + platform::kNsPerMs);
    out = pool_.acquire();
  }
  ReadResult result = inner_.read(raw_, timeout_ns);
  if (result.status != ReadStatus::kOk) return result;
  const CameraCalibration& lens = undistorter_.fisheye();
  if (raw_.width != lens.width || raw_.height != lens.height) {
    const std::string message = fmt::format("camera '{}': frame is {}x{}, its fisheye calibration {}x{}",
                                            inner_.name(), raw_.width, raw_.height, lens.width, lens.height);
    raw_.buffer = {};
    return {ReadStatus::kError, message};
  }
  const CameraCalibration& pinhole = undistorter_.pinhole();
  cv::Mat image(pinhole.height, pinhole.width, raw_.format == PixelFormat::kGray8 ? CV_8UC1 : CV_8UC3,
                out.data());
  undistorter_.apply(raw_.image(), image);
  frame.sequence = raw_.sequence;
  frame.camera = raw_.camera;
  frame.t_capture_ns = raw_.t_capture_ns;
  frame.t_sensor_ns = raw_.t_sensor_ns;
  frame.width = pinhole.width;
  frame.height = pinhole.height;
  frame.format = raw_.format;
  frame.buffer = std::move(out);
  raw_.buffer = {};  // back to the wrapped camera's pool at once
  return result;
}

}  // namespace retrace::drivers
