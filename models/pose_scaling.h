// Min-max scaling of the pose regressor's targets (paper III-B, Eq. 4): translation and
// quaternion components are each mapped from their training range [min, max] to
// [scaled_min, scaled_max] (default [0, 1]), so one loss weighs them alike. The model predicts
// scaled values; unscale_pose() restores metres and a unit quaternion.
//
// Component order, everywhere a pose vector crosses a file or network boundary:
//   tx ty tz qx qy qz qw   (TUM's order; the relative pose T_a_b of image b's camera in image a's)
#pragma once

#include <array>
#include <string>

#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::models {

using PoseVector = std::array<double, 7>;

inline constexpr std::array<const char*, 7> kPoseComponents = {"tx", "ty", "tz", "qx", "qy", "qz", "qw"};

struct PoseScaling {
  PoseVector min{};  // per component, of the training targets
  PoseVector max{};
  double scaled_min = 0.0;
  double scaled_max = 1.0;

  bool operator==(const PoseScaling&) const = default;
};

// Checks every range is finite and non-empty (max > min) and scaled_max > scaled_min; the error
// names the component ("pose_scaling.max[qw]").
platform::Status validate(const PoseScaling& scaling);

// raw -> scaled: scaled_min + (scaled_max - scaled_min) * (d - min) / (max - min), computed with
// std::lerp so the range ends map exactly.
PoseVector scale_pose(const PoseScaling& scaling, const PoseVector& raw);
// scaled -> raw: the exact algebraic inverse of scale_pose (no clamping: a prediction outside
// [scaled_min, scaled_max] extrapolates, which is what the trained network means by it).
PoseVector unscale_pose(const PoseScaling& scaling, const PoseVector& scaled);

// The regressor's 7 scaled outputs as a pose: unscale, then renormalise the quaternion (the
// network is trained without a unit-norm constraint, paper III-B). Fails when the quaternion is
// (near) zero, since no rotation can be read from it.
platform::Result<platform::Pose> pose_from_outputs(const PoseScaling& scaling,
                                                   const std::array<float, 7>& outputs);

// The relative pose of an opposite-view pair (T_query_positive, camera frames): the regressor's
// translation with the rotation of the opposite-view hypothesis, a half turn about the vehicle's
// vertical axis, `up_cam` in camera coordinates (R_vehicle_cam⁻¹ · z_vehicle: for a camera pitched
// down by p it is tilted p from -y, and a half turn about -y instead would be 2p wrong). The
// shipped regressor has not learnt that turn (it predicts about the mean rotation of its training
// pairs, docs/results.md), while two passes along one road face each other to within the road's
// bend. The pipeline and `retrace eval pose` both use this.
platform::Pose opposite_view_pose(const platform::Pose& regressed_T_query_positive,
                                  const Eigen::Vector3d& up_cam);
// The vehicle's up axis in the coordinates of a camera mounted at T_vehicle_cam.
Eigen::Vector3d up_in_camera(const platform::Pose& T_vehicle_cam);

// A pose as the 7 raw (unscaled) targets in kPoseComponents order, for training data.
//
// q and -q are the same rotation, but not the same regression target: with signs as they come
// (from ground-truth files and quaternion products), half the opposite-direction pairs had qy = +1
// and half qy = -1 for the same half turn, and the MSE optimum between them is no rotation at all.
// So the sign is fixed: the quaternion is taken on the side of the quarter turn about the camera's
// vertical axis (y, down), i.e. with qw + qy >= 0. Relative rotations of loop closures are turns
// about the vertical near 0° (same direction) or near 180° (opposite); on this hemisphere both are
// continuous, and the cut lies at -90°, where no loop closure is.
PoseVector pose_to_vector(const platform::Pose& pose);

// JSON text of the "pose_scaling" metadata value and its strict parser.
std::string to_json(const PoseScaling& scaling);
platform::Result<PoseScaling> pose_scaling_from_json(std::string_view json);

}  // namespace retrace::models
