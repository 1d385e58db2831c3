#include "pipeline/verifiers.h"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

namespace retrace::pipeline {
namespace {

// The heading of a pose between two vehicle frames (x forward, y left, z up): its yaw about z.
double planar_yaw(const platform::Pose& pose) { return platform::PlanarPose::from_pose(pose).yaw_rad; }

}  // namespace

const RigCamera* RigCameras::camera(int id) const {
  const auto found = std::ranges::find_if(rig_, [&](const RigCamera& c) { return c.camera == id; });
  return found == rig_.end() ? nullptr : &*found;
}

const PinholeCamera* RigCameras::model_of(int id) const {
  if (rig_.empty()) return keyframe_camera_ ? &*keyframe_camera_ : nullptr;  // one camera: every row is its
  const RigCamera* c = camera(id);
  return c != nullptr ? &c->model : nullptr;
}

double axis_yaw(const RigCamera& camera) {
  const Eigen::Vector3d axis = camera.T_vehicle_cam.q * Eigen::Vector3d::UnitZ();
  return std::atan2(axis.y(), axis.x());
}

Direction vehicle_direction(const platform::Pose& T_match_query_vehicle) {
  return (T_match_query_vehicle.q * Eigen::Vector3d::UnitX()).x() < 0 ? Direction::kOpposite
                                                                      : Direction::kSame;
}

std::optional<ViewCheck> PnpVerifier::check(const QueryView& query, const DatabaseRow& match,
                                            const RigCameras& rig, std::optional<int> min_inliers) const {
  VerificationOptions options = options_;
  if (min_inliers) options.min_inliers = *min_inliers;
  const KeyframeGeometry& q = *query.geometry;
  const KeyframeGeometry& m = match.geometry;
  if (q.empty() || m.empty()) return std::nullopt;
  // PnP needs 3-D points on one side: the match's stereo points, or else the query's (a monocular
  // view in the database against a stereo view now), the pose then inverted.
  const bool reverse = m.with_depth < options.min_inliers && q.with_depth >= options.min_inliers;
  const PinholeCamera* model = rig.model_of(reverse ? match.ref.camera : query.camera);
  if (model == nullptr) return std::nullopt;
  VerificationResult result = reverse ? verify_pnp(m, q, *model, options) : verify_pnp(q, m, *model, options);
  if (reverse && result.verified) result.T_match_query = result.T_match_query.inverse();
  ViewCheck out{"pnp",        result.verified,         result.matches, result.inliers, result.T_match_query,
                std::nullopt, std::move(result.reason)};
  const RigCamera* qc = rig.camera(query.camera);
  const RigCamera* mc = rig.camera(match.ref.camera);
  if (out.verified && qc != nullptr && mc != nullptr) {
    out.T_match_query_vehicle = mc->T_vehicle_cam * out.T_match_query * qc->T_vehicle_cam.inverse();
  }
  return out;
}

std::optional<ViewCheck> GroundVerifier::check(const KeyframeRef& query_ref, const QueryView& query,
                                               const DatabaseRow& match, const RigCameras& rig) const {
  const GroundFeatures& q_ground = query.geometry->ground;
  if (q_ground.empty() || match.geometry.ground.empty()) return std::nullopt;
  const RigCamera* q = rig.camera(query.camera);
  const RigCamera* m = rig.camera(match.ref.camera);
  if (q == nullptr || m == nullptr) return std::nullopt;
  // Odometry knows, within a session, which way both vehicles faced: views it says face the same
  // way are PnP's, and skipping them keeps the check off most candidates (it costs milliseconds each).
  if (query_ref.odometry_yaw_rad && match.ref.odometry_yaw_rad && match.ref.session == query_ref.session) {
    const double between =
        (*query_ref.odometry_yaw_rad + axis_yaw(*q)) - (*match.ref.odometry_yaw_rad + axis_yaw(*m));
    if (std::abs(platform::wrap_angle(between)) < M_PI / 2) return std::nullopt;
  }
  GroundResult result = register_ground(q_ground, match.geometry.ground, options_);
  ViewCheck out{"ground", result.verified, result.matches,          result.inliers,
                {},       std::nullopt,    std::move(result.reason)};
  if (!out.verified) return out;
  out.T_match_query_vehicle = result.T_match_query_vehicle;
  out.T_match_query = m->T_vehicle_cam.inverse() * result.T_match_query_vehicle * q->T_vehicle_cam;
  // The query camera's axis in the match camera's frame: a same-facing pair is PnP's to verify.
  if ((out.T_match_query.q * Eigen::Vector3d::UnitZ()).z() > 0) {
    out.verified = false;
    out.reason = "the road surface matches, but the views face the same way (PnP's case)";
  }
  return out;
}

std::string OdometryConsistency::disagreement(const DatabaseRow& query, const DatabaseRow& match,
                                              const platform::Pose& T_match_query_vehicle) const {
  std::string conflict = position_conflict(query, match, T_match_query_vehicle);
  return conflict.empty() ? heading_conflict(query.ref, match.ref, T_match_query_vehicle) : conflict;
}

void OdometryConsistency::record(const KeyframeRef& query, const KeyframeRef& match,
                                 const platform::Pose& T_match_query_vehicle) {
  last_verified_ = VerifiedClosure{query, match, planar_yaw(T_match_query_vehicle)};
}

std::string OdometryConsistency::position_conflict(const DatabaseRow& query, const DatabaseRow& match,
                                                   const platform::Pose& pose_vehicle) const {
  if (options_.odometry_window_m <= 0 || query.ref.session != session_ || match.ref.session != session_)
    return "";
  const double travelled = query.ref.s_m - match.ref.s_m;
  if (travelled < 0 || travelled > options_.odometry_window_m || !match.ref.odometry_yaw_rad) return "";
  if (!query.odometry || !match.odometry) return "";
  const Eigen::Vector2d predicted = Eigen::Rotation2Dd(-*match.ref.odometry_yaw_rad) *
                                    (query.odometry->translation() - match.odometry->translation());
  const double off = (pose_vehicle.t.head<2>() - predicted).norm();
  const double tolerance = options_.odometry_tol_abs_m + options_.odometry_tol_rel * travelled;
  if (off <= tolerance) return "";
  return fmt::format(
      "the pose puts the query vehicle {:.1f} m from where dead reckoning over {:.1f} m of travel puts it "
      "({:.1f} m from the match vehicle), more than odometry_tol_abs_m + odometry_tol_rel x travel = {:.1f} "
      "m",
      off, travelled, predicted.norm(), tolerance);
}

std::string OdometryConsistency::heading_conflict(const KeyframeRef& query, const KeyframeRef& match,
                                                  const platform::Pose& pose) const {
  if (!last_verified_ || options_.consistency_yaw_deg <= 0) return "";
  const VerifiedClosure& last = *last_verified_;
  const double travelled = query.s_m - last.query.s_m;
  // Both sides near the last closure: odometry yaw carries a heading over a few metres to well under
  // a degree, not from one end of a matched session to the other (a keyframe that closed an
  // opposite loop to the far end of the first pass and now a same-direction one to its start).
  if (travelled > options_.consistency_window_m || match.session != last.match.session ||
      std::abs(match.s_m - last.match.s_m) > options_.consistency_window_m) {
    return "";
  }
  if (!query.odometry_yaw_rad || !last.query.odometry_yaw_rad || !match.odometry_yaw_rad ||
      !last.match.odometry_yaw_rad) {
    return "";  // no yaw-rate signal, or a match from the map
  }
  // Both vehicles turned by what their odometry says since the last closure: its heading, carried over.
  const double predicted = last.yaw_rad + (*query.odometry_yaw_rad - *last.query.odometry_yaw_rad) -
                           (*match.odometry_yaw_rad - *last.match.odometry_yaw_rad);
  const double error_deg = std::abs(platform::wrap_angle(planar_yaw(pose) - predicted)) * 180.0 / M_PI;
  if (error_deg <= options_.consistency_yaw_deg) return "";
  return fmt::format(
      "the PnP pose's heading is {:.0f} deg off what the closure of keyframe {} to {} and odometry give "
      "({:.1f} m of travel since), more than consistency_yaw_deg {}",
      error_deg, last.query.keyframe, last.match.keyframe, travelled, options_.consistency_yaw_deg);
}

}  // namespace retrace::pipeline
