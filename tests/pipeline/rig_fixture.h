// The one-camera rig the match-stage tests share: a 640 x 480 pinhole (fx = fy = 320) mounted on the
// vehicle's x axis (x right, y down, z forward), 1 m ahead of the vehicle origin and 2.5 m up.
#pragma once

#include <Eigen/Geometry>

#include "pipeline/match_rows.h"

namespace retrace::pipeline::fixture {

inline PinholeCamera test_camera() { return {320.0, 320.0, 319.5, 239.5, {0, 0, 0, 0, 0}}; }

inline RigCamera front_camera() {
  Eigen::Matrix3d R;
  R.col(0) = -Eigen::Vector3d::UnitY();
  R.col(1) = -Eigen::Vector3d::UnitZ();
  R.col(2) = Eigen::Vector3d::UnitX();
  RigCamera c;
  c.camera = 0;
  c.model = test_camera();
  c.T_vehicle_cam.q = Eigen::Quaterniond(R);
  c.T_vehicle_cam.t = {1.0, 0.0, 2.5};
  return c;
}

inline RigCameras front_rig() { return RigCameras(test_camera(), {front_camera()}); }

}  // namespace retrace::pipeline::fixture
