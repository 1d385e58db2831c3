// What the match stage keeps of each keyframe view besides its descriptor, and the query views it
// searches with: the types the candidate sources (candidate_sources.h) and the verifiers
// (verifiers.h) share, so each of them is a small class that borrows these rows for one call.
#pragma once

#include <cstddef>
#include <optional>
#include <span>
#include <vector>

#include "pipeline/events.h"
#include "pipeline/half.h"
#include "pipeline/keyframe_database.h"
#include "pipeline/verification.h"
#include "platform/planar_pose.h"

namespace retrace::pipeline {

// One database row (a keyframe view): parallel to the KeyframeDatabase's rows.
struct DatabaseRow {
  KeyframeRef ref;
  // The pose regressor's branch vector in fp16: it is most of what a keyframe costs in memory
  // (VGG16 conv5 at 224², 25 088 values: 49 KiB instead of 98), and the regressor head sees it
  // quantized to int8 anyway. docs/benchmarks.md measures what it changes in the poses.
  std::vector<detail::Half> branch;
  KeyframeGeometry geometry;  // empty for keyframes preloaded from a version-1 map
  // The vehicle's dead-reckoned pose at the keyframe in its session's odometry frame (travelled
  // distance integrated along the yaw-rate heading); none without a yaw-rate signal and for
  // keyframes from the map. What the position check and the pose prior read.
  std::optional<platform::PlanarPose> odometry;
};

// One view of the query keyframe: the keyframe camera's, then the rig's other cameras'.
struct QueryView {
  int camera = 0;
  std::span<const float> descriptor;
  const KeyframeGeometry* geometry = nullptr;
};

// A candidate: a query view and a database row, with the row's descriptor score.
struct ViewCandidate {
  std::size_t view = 0;  // index into the query's views
  SearchHit hit;
};

// The rig's cameras as matching needs them: intrinsics by camera id (verification) and each
// camera's mounting (poses between vehicle frames). With no rig, every row is the keyframe camera's.
class RigCameras {
 public:
  RigCameras() = default;
  RigCameras(std::optional<PinholeCamera> keyframe_camera, std::vector<RigCamera> rig)
      : keyframe_camera_(std::move(keyframe_camera)), rig_(std::move(rig)) {}

  const RigCamera* camera(int id) const;
  const PinholeCamera* model_of(int id) const;
  bool calibrated() const { return keyframe_camera_.has_value(); }

 private:
  std::optional<PinholeCamera> keyframe_camera_;
  std::vector<RigCamera> rig_;
};

// The direction of a camera's optical axis on the ground, in the vehicle frame (radians).
double axis_yaw(const RigCamera& camera);

}  // namespace retrace::pipeline
