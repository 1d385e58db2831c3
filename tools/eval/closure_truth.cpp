// The correct-loop-closure rules of every command; see closure_truth.h.
#include "tools/eval/closure_truth.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "drivers/camera/undistortion.h"

namespace retrace::tools::eval {

namespace {

constexpr double kRadToDeg = 180.0 / M_PI;

Eigen::Vector3d optical_axis(const platform::Pose& T_world_cam) {
  return T_world_cam.q * Eigen::Vector3d::UnitZ();
}

mine::ClosureDirection to_mine(pipeline::Direction d) {
  switch (d) {
    case pipeline::Direction::kSame:
      return mine::ClosureDirection::kSame;
    case pipeline::Direction::kOpposite:
      return mine::ClosureDirection::kOpposite;
    case pipeline::Direction::kUnknown:
      break;
  }
  return mine::ClosureDirection::kUnknown;
}

// Mining's options with the backward window closed when there is no field of view to place it in.
mine::MineOptions view_options(const ClosureTruthOptions& o, double hfov_rad) {
  mine::MineOptions view = o.view;
  if (!(hfov_rad > 0)) view.backward_max_m = -std::numeric_limits<double>::infinity();
  return view;
}

}  // namespace

std::string describe_pose_rule(const ClosureTruthOptions& o) {
  return fmt::format("pose rule: {} m / {} deg (opposite regressed: {} m / {} deg)", o.translation_m,
                     o.rotation_deg, o.opposite_translation_m, o.opposite_rotation_deg);
}

std::string describe_view_overlap_rule(const ClosureTruthOptions& o, bool window) {
  return fmt::format(
      "view-overlap rule: same direction within {} m and heading within {} deg; opposite: heading 180 +- {} "
      "deg and within {} m{}",
      o.radius_m, o.view.heading_tol_deg, o.view.heading_tol_deg, o.radius_m,
      window ? fmt::format(" or in the query's field of view {}-{} m ahead", o.view.backward_min_m,
                           o.view.backward_max_m)
             : std::string());
}

bool truth_opposite(const platform::Pose& T_world_a, const platform::Pose& T_world_b) {
  return optical_axis(T_world_a).dot(optical_axis(T_world_b)) <= 0.0;
}

std::string view_overlap_rejection(const platform::Pose& T_world_query, const platform::Pose& T_world_match,
                                   pipeline::Direction direction, double hfov_rad,
                                   const ClosureTruthOptions& options) {
  return mine::closure_rejection(T_world_query, T_world_match, to_mine(direction), hfov_rad,
                                 view_options(options, hfov_rad), options.radius_m);
}

ViewOverlap view_overlap(const platform::Pose& T_world_query, const platform::Pose& T_world_match,
                         double hfov_rad, const ClosureTruthOptions& options) {
  if (mine::heading_difference(T_world_query, T_world_match) < M_PI / 2) {
    return view_overlap_rejection(T_world_query, T_world_match, pipeline::Direction::kSame, hfov_rad, options)
                   .empty()
               ? ViewOverlap::kSame
               : ViewOverlap::kNone;
  }
  return view_overlap_rejection(T_world_query, T_world_match, pipeline::Direction::kOpposite, hfov_rad,
                                options)
                 .empty()
             ? ViewOverlap::kOpposite
             : ViewOverlap::kNone;
}

std::string effective_pose_source(const pipeline::LoopClosureEvent& e) {
  if (!e.pose_source.empty()) return e.pose_source;
  // Before pose_source existed, the regressor was the only source of a pose across a 180° turn.
  return e.relative_pose && e.direction == pipeline::Direction::kOpposite ? "regressor" : "";
}

pipeline::Direction direction_label(const pipeline::LoopClosureEvent& e, pipeline::Direction view_direction) {
  if (e.view != pipeline::Direction::kUnknown) return e.view;
  if (view_direction != pipeline::Direction::kUnknown) return view_direction;
  return e.direction;
}

std::optional<platform::Pose> view_pose(const platform::Pose& T_world_gt, int camera,
                                        std::span<const platform::Pose> T_gt_cam) {
  if (T_gt_cam.empty()) return T_world_gt;  // one camera: the ground-truth one
  if (camera < 0 || camera >= static_cast<int>(T_gt_cam.size())) return std::nullopt;
  return T_world_gt * T_gt_cam[static_cast<std::size_t>(camera)];
}

platform::Result<std::vector<platform::Pose>> cameras_in_groundtruth_frame(
    const drivers::recording::RecordingInfo& info) {
  if (info.cameras.empty())
    return platform::make_error("recording.yaml: field 'cameras': expected at least one camera");
  const auto gt =
      std::ranges::find_if(info.cameras, [&](const auto& c) { return c.name == info.groundtruth_frame; });
  if (!info.groundtruth_frame.empty() && gt == info.cameras.end()) {
    return platform::make_error("recording.yaml: field 'groundtruth.frame': camera '{}' is not listed",
                                info.groundtruth_frame);
  }
  const platform::Pose T_vehicle_gt = (gt == info.cameras.end() ? info.cameras.front() : *gt).T_vehicle_cam;
  std::vector<platform::Pose> out;
  for (const auto& c : info.cameras) out.push_back(T_vehicle_gt.inverse() * c.T_vehicle_cam);
  return out;
}

ClosureTruth judge_closure(const pipeline::LoopClosureEvent& e, const platform::Pose& T_world_query,
                           const platform::Pose& T_world_match, double hfov_rad,
                           const ClosureTruthOptions& options, pipeline::Direction view_direction) {
  ClosureTruth out;
  out.has_truth = true;
  out.distance_m = (T_world_query.t - T_world_match.t).norm();
  out.heading_deg = mine::heading_difference(T_world_query, T_world_match) * kRadToDeg;
  out.truth_opposite = truth_opposite(T_world_query, T_world_match);
  const pipeline::Direction label = direction_label(e, view_direction);
  out.direction_labelled = label != pipeline::Direction::kUnknown;
  out.direction_label_ok =
      out.direction_labelled && (label == pipeline::Direction::kOpposite) == out.truth_opposite;
  out.view_overlap_reason = view_overlap_rejection(T_world_query, T_world_match, label, hfov_rad, options);
  out.view_overlap_ok = out.view_overlap_reason.empty();
  if (e.relative_pose) {
    out.has_pose = true;
    const platform::Pose T_match_query = T_world_match.inverse() * T_world_query;
    out.translation_error_m = (e.relative_pose->t - T_match_query.t).norm();
    out.rotation_error_deg = platform::rotation_angle(e.relative_pose->q, T_match_query.q) * kRadToDeg;
    out.regressor_tolerance = effective_pose_source(e) == "regressor";
    const double max_t = out.regressor_tolerance ? options.opposite_translation_m : options.translation_m;
    const double max_r = out.regressor_tolerance ? options.opposite_rotation_deg : options.rotation_deg;
    out.pose_ok = out.translation_error_m <= max_t && out.rotation_error_deg <= max_r;
  }
  return out;
}

ClosureTruth judge_closure(const pipeline::LoopClosureEvent& e, const platform::Trajectory& truth,
                           double hfov_rad, const ClosureTruthOptions& options,
                           pipeline::Direction view_direction, std::span<const platform::Pose> T_gt_cam) {
  auto q = truth.at(e.query.t_ns);
  auto m = truth.at(e.match.t_ns);
  if (!q || !m) return {};
  const auto query = view_pose(*q, e.query.camera, T_gt_cam);
  const auto match = view_pose(*m, e.match.camera, T_gt_cam);
  if (!query || !match) return {};
  return judge_closure(e, *query, *match, hfov_rad, options, view_direction);
}

platform::Result<double> groundtruth_hfov(const drivers::recording::RecordingInfo& info) {
  if (info.cameras.empty())
    return platform::make_error("recording.yaml: field 'cameras': expected at least one camera");
  if (info.groundtruth_frame.empty()) return drivers::horizontal_fov_rad(info.cameras.front());
  for (const auto& c : info.cameras) {
    if (c.name == info.groundtruth_frame) return drivers::horizontal_fov_rad(c);
  }
  return platform::make_error("recording.yaml: field 'groundtruth.frame': camera '{}' is not listed",
                              info.groundtruth_frame);
}

}  // namespace retrace::tools::eval
