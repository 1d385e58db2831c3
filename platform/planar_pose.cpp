#include "platform/planar_pose.h"

#include <cmath>

#include <Eigen/Geometry>

namespace retrace::platform {

double wrap_angle(double radians) { return std::remainder(radians, 2 * M_PI); }

PlanarPose PlanarPose::inverse() const {
  const double c = std::cos(yaw_rad), s = std::sin(yaw_rad);
  return {-(c * x + s * y), -(-s * x + c * y), -yaw_rad};
}

PlanarPose PlanarPose::operator*(const PlanarPose& other) const {
  const Eigen::Vector2d p = *this * other.translation();
  return {p.x(), p.y(), wrap_angle(yaw_rad + other.yaw_rad)};
}

Eigen::Vector2d PlanarPose::operator*(const Eigen::Vector2d& p) const {
  return Eigen::Rotation2Dd(yaw_rad) * p + translation();
}

Pose PlanarPose::to_pose() const {
  Pose pose;
  pose.t = Eigen::Vector3d(x, y, 0);
  pose.q = Eigen::Quaterniond(Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()));
  return pose;
}

PlanarPose PlanarPose::from_pose(const Pose& pose) {
  const Eigen::Matrix3d R = pose.rotation();
  return {pose.t.x(), pose.t.y(), std::atan2(R(1, 0), R(0, 0))};
}

}  // namespace retrace::platform
