#include "tools/synth/sensors.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "drivers/can/odometry/j1939.h"

namespace retrace::tools::synth {

using platform::Pose;

namespace {
constexpr double kPi = std::numbers::pi;
}

StereoRig make_rig(const CameraParams& params) {
  StereoRig rig;
  rig.intrinsics.width = params.width;
  rig.intrinsics.height = params.height;
  rig.intrinsics.fx = 0.5 * params.width / std::tan(0.5 * params.hfov_deg * kPi / 180.0);
  rig.intrinsics.fy = rig.intrinsics.fx;  // square pixels
  rig.intrinsics.cx = 0.5 * (params.width - 1);
  rig.intrinsics.cy = 0.5 * (params.height - 1);
  rig.baseline_m = params.baseline_m;
  // Camera axes in the vehicle frame, pitched down by pitch_deg about the camera's x axis.
  const double p = params.pitch_deg * kPi / 180.0;
  Eigen::Matrix3d R;
  R.col(0) = Eigen::Vector3d(0, -1, 0);                       // x right
  R.col(1) = Eigen::Vector3d(-std::sin(p), 0, -std::cos(p));  // y down
  R.col(2) = Eigen::Vector3d(std::cos(p), 0, -std::sin(p));   // z forward
  rig.T_vehicle_left.q = Eigen::Quaterniond(R).normalized();
  rig.T_vehicle_left.t = Eigen::Vector3d(params.forward_m, 0.5 * params.baseline_m, params.height_m);
  rig.T_left_right.t = Eigen::Vector3d(params.baseline_m, 0, 0);
  rig.T_vehicle_right = rig.T_vehicle_left * rig.T_left_right;
  return rig;
}

std::vector<drivers::recording::CameraCalibration> calibrations(const StereoRig& rig) {
  std::vector<drivers::recording::CameraCalibration> out(2);
  for (int i = 0; i < 2; ++i) {
    auto& c = out[static_cast<std::size_t>(i)];
    c.name = i == 0 ? "left" : "right";
    c.width = rig.intrinsics.width;
    c.height = rig.intrinsics.height;
    c.fx = rig.intrinsics.fx;
    c.fy = rig.intrinsics.fy;
    c.cx = rig.intrinsics.cx;
    c.cy = rig.intrinsics.cy;
    c.distortion_model = "radtan";
    c.distortion = {0, 0, 0, 0, 0};
    c.T_vehicle_cam = i == 0 ? rig.T_vehicle_left : rig.T_vehicle_right;
  }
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

}  // namespace retrace::tools::synth
