// Rigid-body geometry on Eigen. A Pose is an SE(3) transform stored as translation + unit
// quaternion; names say which frames it joins: T_world_cam maps points in camera coordinates to
// world coordinates (p_world = T_world_cam * p_cam). Quaternions are Eigen's (w, x, y, z in
// memory as x, y, z, w); files state their own order where they cross a file boundary.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "platform/clock.h"
#include "platform/result.h"

namespace retrace::platform {

struct Pose {
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();

  static Pose identity() { return {}; }
  static Pose from_matrix(const Eigen::Matrix4d& m);
  Eigen::Matrix4d matrix() const;
  Eigen::Matrix3d rotation() const { return q.toRotationMatrix(); }

  Pose inverse() const;
  // (A * B) maps B's source frame into A's target frame: T_a_c = T_a_b * T_b_c.
  Pose operator*(const Pose& other) const;
  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return q * p + t; }
};

// Angle of the rotation between two orientations, in radians, in [0, pi].
double rotation_angle(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b);

// Interpolates between a (alpha = 0) and b (alpha = 1): linear in translation, slerp in rotation
// (taking the shorter arc).
Pose interpolate(const Pose& a, const Pose& b, double alpha);

struct StampedPose {
  TimeNs t_ns = 0;
  Pose pose;
};

// A time-ordered sequence of poses that can be sampled at any timestamp inside its span.
class Trajectory {
 public:
  Trajectory() = default;
  // Poses must be strictly increasing in time; returns an error naming the first offending index.
  static Result<Trajectory> from_samples(std::vector<StampedPose> samples);

  // The pose at t_ns, interpolated between the neighbouring samples. Fails outside the span.
  Result<Pose> at(TimeNs t_ns) const;

  const std::vector<StampedPose>& samples() const { return samples_; }
  bool empty() const { return samples_.empty(); }
  std::size_t size() const { return samples_.size(); }

 private:
  std::vector<StampedPose> samples_;
};

}  // namespace retrace::platform
