// A pose on the ground plane: position (metres) and yaw (radians, counter-clockwise from x). What
// dead reckoning from wheel speed and yaw rate knows of a vehicle, and what the bird's-eye checks
// of opposite views measure between two vehicles (docs/verification.md).
#pragma once

#include <Eigen/Core>

#include "platform/geometry.h"

namespace retrace::platform {

struct PlanarPose {
  double x = 0, y = 0, yaw_rad = 0;

  PlanarPose inverse() const;
  // T_a_c = T_a_b * T_b_c, as for Pose.
  PlanarPose operator*(const PlanarPose& other) const;
  Eigen::Vector2d operator*(const Eigen::Vector2d& p) const;
  Eigen::Vector2d translation() const { return {x, y}; }
  // The same pose in 3-D: z, roll and pitch 0.
  Pose to_pose() const;
  // The planar part of a 3-D pose: its translation's x, y and its yaw about z.
  static PlanarPose from_pose(const Pose& pose);
};

// An angle wrapped into [-pi, pi].
double wrap_angle(double radians);

}  // namespace retrace::platform
