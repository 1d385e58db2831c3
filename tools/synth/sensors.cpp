#include "tools/synth/sensors.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "drivers/can/odometry/j1939.h"

namespace retrace::tools::synth {

using platform::Pose;

namespace {
constexpr double kPi = std::numbers::pi;
}

namespace {

// The intrinsics of either lens: a pinhole's fx = (w/2) / tan(hfov/2); an equidistant fisheye's
// r = f * theta reaches the image's side edges at theta = hfov/2, so f = (w/2) / (hfov/2).
PinholeCamera intrinsics(const std::string& lens, int width, int height, double hfov_deg) {
  PinholeCamera c;
  c.width = width;
  c.height = height;
  const double half_fov = 0.5 * hfov_deg * kPi / 180.0;
  c.fx = lens == "fisheye" ? 0.5 * width / half_fov : 0.5 * width / std::tan(half_fov);
  c.fy = c.fx;  // square pixels
  c.cx = 0.5 * (width - 1);
  c.cy = 0.5 * (height - 1);
  return c;
}

// Camera axes in the vehicle frame for a camera looking along yaw_deg (0: forward, 90: left),
// pitched down by pitch_deg about the camera's x axis.
Eigen::Quaterniond camera_orientation(double yaw_deg, double pitch_deg) {
  const double p = pitch_deg * kPi / 180.0;
  const double y = yaw_deg * kPi / 180.0;
  const Eigen::Vector3d ahead(std::cos(y), std::sin(y), 0);
  const Eigen::Vector3d right(std::sin(y), -std::cos(y), 0);
  Eigen::Matrix3d R;
  // Written out per component (0.0 - ...) so that a forward camera gets exactly the matrix it always
  // had, without negative zeros, and recordings stay byte-identical.
  const double sp = std::sin(p), cp = std::cos(p);
  R.col(0) = right;                                                             // x right
  R.col(1) = Eigen::Vector3d(0.0 - sp * ahead.x(), 0.0 - sp * ahead.y(), -cp);  // y down
  R.col(2) = Eigen::Vector3d(cp * ahead.x(), cp * ahead.y(), -sp);              // z forward
  return Eigen::Quaterniond(R).normalized();
}

}  // namespace

StereoRig make_rig(const CameraParams& params, const std::vector<ExtraCameraParams>& extra) {
  StereoRig rig;
  rig.intrinsics = intrinsics(params.lens, params.width, params.height, params.hfov_deg);
  rig.fisheye = params.lens == "fisheye";
  rig.baseline_m = params.baseline_m;
  rig.T_vehicle_left.q = camera_orientation(0.0, params.pitch_deg);
  rig.T_vehicle_left.t = Eigen::Vector3d(params.forward_m, 0.5 * params.baseline_m, params.height_m);
  rig.T_left_right.t = Eigen::Vector3d(params.baseline_m, 0, 0);
  rig.T_vehicle_right = rig.T_vehicle_left * rig.T_left_right;
  for (const auto& c : extra) {
    RigCamera camera;
    camera.name = c.name;
    camera.intrinsics = intrinsics(c.lens, params.width, params.height, c.hfov_deg);
    camera.fisheye = c.lens == "fisheye";
    camera.T_vehicle_cam.q = camera_orientation(c.yaw_deg, c.pitch_deg);
    camera.T_vehicle_cam.t = Eigen::Vector3d(c.forward_m, c.lateral_m, c.height_m);
    camera.T_left_cam = rig.T_vehicle_left.inverse() * camera.T_vehicle_cam;
    rig.extra.push_back(std::move(camera));
  }
  return rig;
}

std::vector<drivers::recording::CameraCalibration> calibrations(const StereoRig& rig) {
  auto calibration = [](const std::string& name, const PinholeCamera& intrinsics, bool fisheye,
                        const platform::Pose& T_vehicle_cam) {
    drivers::recording::CameraCalibration c;
    c.name = name;
    c.width = intrinsics.width;
    c.height = intrinsics.height;
    c.fx = intrinsics.fx;
    c.fy = intrinsics.fy;
    c.cx = intrinsics.cx;
    c.cy = intrinsics.cy;
    // An ideal lens of either model: cv::fisheye's equidistant with k1..k4 = 0, or a plain pinhole.
    c.distortion_model = fisheye ? "equidistant" : "radtan";
    c.distortion.assign(fisheye ? 4 : 5, 0.0);
    c.T_vehicle_cam = T_vehicle_cam;
    return c;
  };
  std::vector<drivers::recording::CameraCalibration> out;
  out.push_back(calibration("left", rig.intrinsics, rig.fisheye, rig.T_vehicle_left));
  out.push_back(calibration("right", rig.intrinsics, rig.fisheye, rig.T_vehicle_right));
  for (const auto& c : rig.extra)
    out.push_back(calibration(c.name, c.intrinsics, c.fisheye, c.T_vehicle_cam));
  return out;
}

Jitter::Jitter(const CameraParams& params, Rng rng)
    : rotation_rad_(params.jitter_deg * kPi / 180.0), translation_m_(params.jitter_m) {
  for (auto& axis : waves_) {
    double power = 0;
    for (int k = 0; k < 4; ++k) {
      Wave w{rng.uniform(0.8, 8.0), rng.uniform(0, 2 * kPi), rng.uniform(0.4, 1.0)};
      power += 0.5 * w.amplitude * w.amplitude;
      axis.push_back(w);
    }
    // Normalise so each axis has unit standard deviation before scaling.
    for (Wave& w : axis) w.amplitude /= std::sqrt(power);
  }
}

Pose Jitter::at(double t, double speed) const {
  // Standing still the engine still shakes the mount a little; driving over roots shakes it more.
  const double level = 0.3 + 0.7 * std::min(1.0, std::abs(speed) / 2.0);
  double v[6];
  for (int a = 0; a < 6; ++a) {
    v[a] = 0;
    for (const Wave& w : waves_[a]) v[a] += w.amplitude * std::sin(2 * kPi * w.frequency_hz * t + w.phase);
  }
  Pose p;
  const Eigen::Vector3d r(v[0], v[1], v[2]);
  const Eigen::Vector3d rot = r * rotation_rad_ * level;
  p.q = rot.norm() > 0 ? Eigen::Quaterniond(Eigen::AngleAxisd(rot.norm(), rot.normalized())) : Eigen::Quaterniond::Identity();
  p.t = Eigen::Vector3d(v[3], v[4], v[5]) * translation_m_ * level;
  return p;
}

std::vector<drivers::CanFrame> simulate_odometry(const Route& route, const OdometryParams& params, double duration_s,
                                                 Rng rng) {
  std::vector<drivers::CanFrame> frames;
  const double period = 1.0 / params.rate_hz;
  const auto period_ns = static_cast<platform::TimeNs>(std::llround(period * 1e9));
  // Slip events: a Poisson process in distance; each lasts 1-3 s with a smooth bump of extra
  // wheel speed (wheels spinning on roots, mud or a slope).
  struct Slip {
    double t0, duration, amount;
  };
  std::vector<Slip> slips;
  if (params.slip_per_km > 0) {
    double s = 0;
    const double mean_gap = 1000.0 / params.slip_per_km;
    while (true) {
      s += -mean_gap * std::log(1.0 - rng.uniform());
      if (s > route.length_m()) break;
      // Time at which the route reaches distance s: search the route's time table via state_at.
      double lo = 0, hi = route.duration_s();
      for (int it = 0; it < 50; ++it) {
        const double mid = 0.5 * (lo + hi);
        (route.state_at(mid).s < s ? lo : hi) = mid;
      }
      slips.push_back({lo, rng.uniform(1.0, 3.0), rng.uniform(0.3, 1.0) * params.slip_max});
    }
  }
  const double bias = params.yaw_rate_bias_rad_s;
  double bias_walk = 0;
  for (platform::TimeNs k = 0;; ++k) {
    const platform::TimeNs t_ccvs = k * period_ns;
    if (static_cast<double>(t_ccvs) * 1e-9 > duration_s) break;
    const double t = static_cast<double>(t_ccvs) * 1e-9;
    const VehicleState st = route.state_at(t);
    double slip = 0;
    for (const Slip& e : slips) {
      if (t >= e.t0 && t < e.t0 + e.duration) slip = std::max(slip, e.amount * std::sin(kPi * (t - e.t0) / e.duration));
    }
    double speed = st.speed * params.speed_scale * (1.0 + slip);
    // A wheel-speed sensor reads exactly zero at standstill; noise only while rolling.
    if (st.speed > 0.02) speed += rng.normal(0, params.speed_noise_mps);
    frames.push_back(drivers::j1939::encode_ccvs(t_ccvs, std::max(0.0, speed), static_cast<std::uint8_t>(params.ccvs_source)));

    const platform::TimeNs t_vdc2 = t_ccvs + period_ns / 2;
    const VehicleState sv = route.state_at(static_cast<double>(t_vdc2) * 1e-9);
    // The gyro bias wanders slowly around its mean (first-order Gauss-Markov, ~50 s correlation).
    bias_walk = 0.999 * bias_walk + rng.normal(0, 0.01 * params.yaw_rate_noise_rad_s);
    const double yaw = sv.yaw_rate + bias + bias_walk + rng.normal(0, params.yaw_rate_noise_rad_s);
    if (static_cast<double>(t_vdc2) * 1e-9 <= duration_s) {
      frames.push_back(drivers::j1939::encode_vdc2(t_vdc2, yaw, static_cast<std::uint8_t>(params.vdc2_source)));
    }
  }
  return frames;
}

void apply_sensor_effects(const SensorParams& sensor, double speed_mps, std::uint64_t seed, int frame,
                          int camera, cv::Mat& bgr) {
  const double sigma = sensor.blur_px_per_mps * speed_mps;
  if (sigma > 0.05) cv::GaussianBlur(bgr, bgr, cv::Size(0, 0), sigma);
  if (sensor.noise_sigma > 0) {
    Rng rng(seed ^ (static_cast<std::uint64_t>(frame) << 8) ^ static_cast<std::uint64_t>(camera),
            kStreamSensor);
    cv::RNG cv_rng(rng.next_u64());
    cv::Mat noise(bgr.size(), CV_32FC3);
    cv_rng.fill(noise, cv::RNG::NORMAL, 0.0, sensor.noise_sigma);
    cv::Mat sum;
    bgr.convertTo(sum, CV_32FC3);
    sum += noise;
    sum.convertTo(bgr, CV_8UC3);  // rounds and saturates
  }
  if (sensor.jpeg_quality > 0) {
    std::vector<std::uint8_t> jpeg;
    cv::imencode(".jpg", bgr, jpeg, {cv::IMWRITE_JPEG_QUALITY, sensor.jpeg_quality});
    bgr = cv::imdecode(jpeg, cv::IMREAD_COLOR);
  }
}

}  // namespace retrace::tools::synth
