// Planar poses, ATE with rigid alignment, and dead reckoning from the CAN log; see drift.h.
#include "tools/eval/drift/drift.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Geometry>

#include "drivers/can/odometry/odometry.h"

namespace retrace::tools::eval::drift {

using platform::make_error;

double wrap_angle(double a) {
  a = std::remainder(a, 2 * M_PI);  // [-pi, pi]
  return a <= -M_PI ? a + 2 * M_PI : a;
}

Pose2 compose(const Pose2& a, const Pose2& b) {
  const double c = std::cos(a.yaw);
  const double s = std::sin(a.yaw);
  return {a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, wrap_angle(a.yaw + b.yaw)};
}

Pose2 between(const Pose2& a, const Pose2& b) {
  const double c = std::cos(a.yaw);
  const double s = std::sin(a.yaw);
  const double dx = b.x - a.x;
  const double dy = b.y - a.y;
  return {c * dx + s * dy, -s * dx + c * dy, wrap_angle(b.yaw - a.yaw)};
}

platform::Result<AteResult> absolute_trajectory_error(const std::vector<Eigen::Vector3d>& estimate,
                                                      const std::vector<Eigen::Vector3d>& truth, bool planar) {
  if (estimate.size() != truth.size()) {
    return make_error("ATE: {} estimated positions but {} ground-truth ones", estimate.size(), truth.size());
  }
  if (estimate.size() < 2) return make_error("ATE: expected at least 2 positions, got {}", estimate.size());
  const int dim = planar ? 2 : 3;
  const auto n = static_cast<Eigen::Index>(estimate.size());
  Eigen::MatrixXd src(dim, n);
  Eigen::MatrixXd dst(dim, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    src.col(i) = estimate[static_cast<std::size_t>(i)].head(dim);
    dst.col(i) = truth[static_cast<std::size_t>(i)].head(dim);
  }
  // Least-squares rotation + translation (Umeyama 1991, without scale: the odometry's scale is
  // part of its error, not something to fit away).
  const Eigen::MatrixXd T = Eigen::umeyama(src, dst, /*with_scaling=*/false);
  const Eigen::MatrixXd aligned = T.topLeftCorner(dim, dim) * src + T.topRightCorner(dim, 1).replicate(1, n);
  AteResult out;
  double sum2 = 0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double e = (aligned.col(i) - dst.col(i)).norm();
    sum2 += e * e;
    out.mean_m += e;
    out.max_m = std::max(out.max_m, e);
    Eigen::Vector3d p = Eigen::Vector3d::Zero();
    p.head(dim) = aligned.col(i);
    out.aligned.push_back(p);
  }
  out.rmse_m = std::sqrt(sum2 / static_cast<double>(n));
  out.mean_m /= static_cast<double>(n);
  return out;
}

platform::Result<std::vector<Pose2>> dead_reckon(const drivers::recording::Recording& recording,
                                                 const std::vector<platform::TimeNs>& times,
                                                 platform::TimeNs step_ns) {
  if (step_ns <= 0) return make_error("dead reckoning: step must be > 0 ns, got {}", step_ns);
  const auto& signals = recording.info().can_signals;
  if (std::none_of(signals.begin(), signals.end(), [](const auto& s) { return s.role == "yaw_rate"; })) {
    return make_error("{}/recording.yaml: can.signals: expected a yaw_rate signal for dead reckoning",
                      recording.directory());
  }
  auto decoder = drivers::odometry::OdometryDecoder::create(signals);
  if (!decoder) return make_error("{}/recording.yaml: {}", recording.directory(), decoder.message());
  const auto& frames = recording.can_frames();
  for (std::size_t i = 0; i < frames.size(); ++i) {
    decoder->add(frames[i], recording.can_interfaces()[recording.can_frame_interface()[i]]);
  }
  const auto first = decoder->first_speed_time();
  if (!first) return make_error("{}/can.log: no wheel-speed frames", recording.directory());
  if (!std::is_sorted(times.begin(), times.end())) return make_error("dead reckoning: times must be ascending");

  auto sample = [&](platform::TimeNs t) -> platform::Result<std::pair<double, double>> {
    auto o = decoder->at(t);
    if (!o) return make_error("{}/can.log: odometry at t_ns {}: {}", recording.directory(), t, o.message());
    return std::make_pair(o->distance_m, o->yaw_rad.value_or(0.0));  // yaw 0 until the first yaw-rate frame
  };
  platform::TimeNs t = *first;
  auto start = sample(t);
  if (!start) return start.error();
  auto [s_prev, yaw_prev] = *start;
  double x = 0;
  double y = 0;
  std::vector<Pose2> out;
  for (platform::TimeNs target : times) {
    if (target < *first) {
      return make_error("{}/can.log: t_ns {} is before the first wheel-speed frame ({})", recording.directory(),
                        target, *first);
    }
    while (t < target) {
      const platform::TimeNs next = std::min(t + step_ns, target);
      auto now = sample(next);
      if (!now) return now.error();
      const auto [s, yaw] = *now;
      const double mid = 0.5 * (yaw_prev + yaw);
      x += (s - s_prev) * std::cos(mid);
      y += (s - s_prev) * std::sin(mid);
      s_prev = s;
      yaw_prev = yaw;
      t = next;
    }
    out.push_back({x, y, wrap_angle(yaw_prev)});
  }
  return out;
}

platform::Result<platform::Pose> groundtruth_camera_on_vehicle(const drivers::recording::RecordingInfo& info) {
  if (info.cameras.empty()) return make_error("recording.yaml: no cameras");
  if (info.groundtruth_frame.empty()) return info.cameras.front().T_vehicle_cam;
  for (const auto& c : info.cameras) {
    if (c.name == info.groundtruth_frame) return c.T_vehicle_cam;
  }
  return make_error("recording.yaml: field 'groundtruth.frame': camera '{}' is not listed", info.groundtruth_frame);
}

Eigen::Vector3d camera_position(const Pose2& vehicle, const platform::Pose& T_vehicle_cam) {
  const Pose2 offset{T_vehicle_cam.t.x(), T_vehicle_cam.t.y(), 0.0};
  const Pose2 cam = compose(vehicle, offset);
  return {cam.x, cam.y, 0.0};
}

Pose2 vehicle_relative_pose(const platform::Pose& T_match_query, const platform::Pose& T_vehicle_cam) {
  return vehicle_relative_pose(T_match_query, T_vehicle_cam, T_vehicle_cam);
}

Pose2 vehicle_relative_pose(const platform::Pose& T_match_query, const platform::Pose& T_vehicle_query_cam,
                            const platform::Pose& T_vehicle_match_cam) {
  const platform::Pose T = T_vehicle_match_cam * T_match_query * T_vehicle_query_cam.inverse();
  const Eigen::Matrix3d R = T.rotation();
  return {T.t.x(), T.t.y(), std::atan2(R(1, 0), R(0, 0))};
}

}  // namespace retrace::tools::eval::drift
