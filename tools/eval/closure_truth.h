// The one definition of a correct loop closure, used by `retrace replay`'s summary, `retrace eval
// loop` and `retrace eval place` (docs/evaluation.md, "What counts as a correct loop closure").
//
// Two levels, because they answer different questions:
//
//   pose rule          (accepted closures; what a pose graph consumes) the published relative_pose
//                      T_match_query agrees with ground truth, T_world_match⁻¹ · T_world_query of the
//                      ground-truth camera, within a translation and a rotation tolerance. A pose the
//                      learned regressor produced for opposite-direction views gets a looser
//                      translation tolerance: it is only known to the paper's few-metre level (its
//                      Tables 1–2), where a PnP-verified pose is metric to centimetres. A closure
//                      without a relative_pose is never correct by this rule.
//   view-overlap rule  (candidates; what mining and `eval place` use) the two cameras see the same
//                      place: mine::closure_rejection(), i.e. same direction within radius_m and
//                      heading within heading_tol_deg; opposite: heading 180° ± heading_tol_deg and
//                      either within radius_m or inside the query's field of view backward_min_m ..
//                      backward_max_m ahead.
//
// The direction by ground truth (the angle between the two optical axes: below 90° is "same") is
// what the pipeline's same/opposite label is checked against.
#pragma once

#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/recording/recording.h"
#include "pipeline/events.h"
#include "platform/geometry.h"
#include "platform/result.h"
#include "tools/mine/mining.h"

namespace retrace::tools::eval {

struct ClosureTruthOptions {
  // Pose rule, for poses verified geometrically (PnP, essential matrix) or of unknown source.
  double translation_m = 1.5;
  double rotation_deg = 10.0;
  // Pose rule for poses the regressor produced (pose_source "regressor"): the paper's level for
  // regressed opposite-view poses.
  double opposite_translation_m = 3.0;
  double opposite_rotation_deg = 10.0;
  // View-overlap rule: the distance of a same-place revisit, and mining's heading tolerance and
  // backward window (heading_tol_deg, backward_min_m, backward_max_m; the rest is unused here).
  double radius_m = 5.0;
  mine::MineOptions view;
};

// "pose rule: 1.5 m / 10 deg (opposite regressed: 3 m / 10 deg)"
std::string describe_pose_rule(const ClosureTruthOptions& options);
// "view-overlap rule: same direction within 5 m and heading within 30 deg; opposite: ..."
std::string describe_view_overlap_rule(const ClosureTruthOptions& options, bool window = true);

// Whether two cameras face opposite ways by ground truth: the angle between their optical axes
// (camera z) is 90° or more.
bool truth_opposite(const platform::Pose& T_world_a, const platform::Pose& T_world_b);

// What one view is to another under the view-overlap rule. Heading below 90° is only tested as a
// same-direction revisit, from 90° only as an opposite one (so with heading_tol_deg 90 every pair
// within the radius is one or the other). `hfov_rad` is the query camera's horizontal field of
// view; 0 or less turns the backward window off (opposite views then count within radius_m only).
enum class ViewOverlap { kNone, kSame, kOpposite };
ViewOverlap view_overlap(const platform::Pose& T_world_query, const platform::Pose& T_world_match,
                         double hfov_rad, const ClosureTruthOptions& options);
// "" if `match` overlaps `query` in `direction` (kUnknown: either), else why not.
std::string view_overlap_rejection(const platform::Pose& T_world_query, const platform::Pose& T_world_match,
                                   pipeline::Direction direction, double hfov_rad,
                                   const ClosureTruthOptions& options);

// The pose source the pose rule applies to an event: its `pose_source` when set; for older logs
// without one, "regressor" when it has a relative_pose and is labelled opposite (the only
// opposite-view pose the pipeline had), else "" (unknown: the strict tolerance).
std::string effective_pose_source(const pipeline::LoopClosureEvent& event);

// The direction label an event carries, which ground truth's optical axes check: whether its views
// face the same way (LoopClosureEvent::view, or the log's `view_direction`, docs/events.md), else,
// for older logs, its `direction`.
// A rig's rear view now and front view then are "same" although the vehicle drove the other way.
pipeline::Direction direction_label(const pipeline::LoopClosureEvent& event,
                                    pipeline::Direction view_direction = pipeline::Direction::kUnknown);

struct ClosureTruth {
  bool has_truth = false;            // both keyframes have a ground-truth pose
  bool view_overlap_ok = false;      // the view-overlap rule, in the labelled direction (unknown: either)
  bool pose_ok = false;              // the pose rule (false without a relative_pose)
  bool has_pose = false;             // the event carries a relative_pose
  bool regressor_tolerance = false;  // the pose was judged with the regressor's tolerance
  double translation_error_m = 0;    // |t - t_true| (0 without a relative pose)
  double rotation_error_deg = 0;     // angle of R⁻¹ R_true, [0, 180] (0 without a relative pose)
  bool truth_opposite = false;       // the cameras face opposite ways (optical axes >= 90° apart)
  bool direction_labelled = false;   // the event says same or opposite (not unknown)
  bool direction_label_ok = false;   // ... and ground truth agrees
  double distance_m = 0;             // camera centres
  double heading_deg = 0;            // ground-plane heading difference, [0, 180]
  std::string view_overlap_reason;   // why view_overlap_ok is false ("" when true)
};

// Judges one event against the ground-truth poses (T_world_cam of the ground-truth camera at the
// query's and the match's time). `hfov_rad`: the ground-truth camera's horizontal field of view.
ClosureTruth judge_closure(const pipeline::LoopClosureEvent& event, const platform::Pose& T_world_query,
                           const platform::Pose& T_world_match, double hfov_rad,
                           const ClosureTruthOptions& options,
                           pipeline::Direction view_direction = pipeline::Direction::kUnknown);

// The same with poses looked up in `truth` at the event's times, composed with `T_gt_cam` (each
// camera in the ground-truth camera's frame, cameras_in_groundtruth_frame; empty: every view is the
// ground-truth camera's); has_truth is false when either time lies outside it or a camera is unknown.
ClosureTruth judge_closure(const pipeline::LoopClosureEvent& event, const platform::Trajectory& truth,
                           double hfov_rad, const ClosureTruthOptions& options,
                           pipeline::Direction view_direction = pipeline::Direction::kUnknown,
                           std::span<const platform::Pose> T_gt_cam = {});

// The pose of a rig's view `camera` from the ground-truth camera's pose T_world_gt: T_world_gt ·
// T_gt_cam[camera] (cameras_in_groundtruth_frame). Empty T_gt_cam: every view is the ground-truth
// camera's. nullopt for a camera the rig does not have.
std::optional<platform::Pose> view_pose(const platform::Pose& T_world_gt, int camera,
                                        std::span<const platform::Pose> T_gt_cam);

// Every camera of the recording in the frame of the camera groundtruth.tum describes, by camera
// index: T_gt_cam = T_vehicle_gt⁻¹ · T_vehicle_cam. Ground truth at t times it is that camera's pose.
platform::Result<std::vector<platform::Pose>> cameras_in_groundtruth_frame(
    const drivers::recording::RecordingInfo& info);

// The horizontal field of view of the camera groundtruth.tum describes (recording.yaml's
// groundtruth.frame, default the first camera). Errors name recording.yaml's field.
platform::Result<double> groundtruth_hfov(const drivers::recording::RecordingInfo& info);

}  // namespace retrace::tools::eval
