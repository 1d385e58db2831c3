// The checks a loop-closure candidate must pass, one small class each (docs/verification.md), chosen
// by which way the two views face:
//   same-facing views      PnpVerifier: the query's features against the keyframe's stereo points;
//   opposite-facing views  StructureVerifier: the two local landmark maps of what stands beside the
//                          road (structure_check.h); GroundVerifier: the road surface between them
//                          (ground_check.h);
// and, for every metric pose any of them finds, OdometryConsistency: the pose must agree with dead
// reckoning (position, within a session) and with the last verified closure (heading).
//
// Thread-safety: the verifiers are immutable after construction; OdometryConsistency is the match
// stage's, called from its thread.
#pragma once

#include <optional>
#include <string>

#include "pipeline/candidate_sources.h"
#include "pipeline/match_rows.h"
#include "pipeline/verification.h"
#include "platform/geometry.h"

namespace retrace::pipeline {

// What a verifier said of one (query view, database row) pair.
struct ViewCheck {
  std::string method;  // "pnp", "ground", "structure"
  bool verified = false;
  int matches = 0;  // descriptor matches (pnp, ground) or landmarks of the query's map (structure)
  int inliers = 0;
  platform::Pose T_match_query;                         // cameras; valid when verified
  std::optional<platform::Pose> T_match_query_vehicle;  // vehicle frames, with a calibrated rig
  std::string reason;                                   // why not verified
};

// Which way the verified pose says the vehicles faced: the query vehicle's forward axis in the match
// vehicle's frame, backwards for an opposite pass.
Direction vehicle_direction(const platform::Pose& T_match_query_vehicle);

class PnpVerifier {
 public:
  explicit PnpVerifier(const VerificationOptions& options) : options_(options) {}
  // PnP between a query view and a row, whichever side has the 3-D points; nullopt when either has
  // no features or the camera model is unknown.
  // `min_inliers` overrides the options' (the pose prior's relaxed check).
  std::optional<ViewCheck> check(const QueryView& query, const DatabaseRow& match, const RigCameras& rig,
                                 std::optional<int> min_inliers = std::nullopt) const;

 private:
  VerificationOptions options_;
};

class GroundVerifier {
 public:
  explicit GroundVerifier(const GroundCheckOptions& options) : options_(options) {}
  // The road surface between a query view and a row; nullopt: not tried (no road-surface features,
  // cameras unknown, or odometry says the two views face the same way, which is PnP's case).
  std::optional<ViewCheck> check(const KeyframeRef& query_ref, const QueryView& query,
                                 const DatabaseRow& match, const RigCameras& rig) const;

 private:
  GroundCheckOptions options_;
};

// Position and heading consistency with odometry (docs/verification.md). Owns the last verified
// closure, which loop tracking reads too.
class OdometryConsistency {
 public:
  OdometryConsistency(const VerificationOptions& options, std::uint32_t session)
      : options_(options), session_(session) {}

  // Why a verified pose between the two vehicles disagrees with odometry: its position within a
  // session, else its heading since the last verified closure ("" if neither says so).
  std::string disagreement(const DatabaseRow& query, const DatabaseRow& match,
                           const platform::Pose& T_match_query_vehicle) const;
  void record(const KeyframeRef& query, const KeyframeRef& match,
              const platform::Pose& T_match_query_vehicle);
  const std::optional<VerifiedClosure>& last_verified() const { return last_verified_; }

 private:
  std::string position_conflict(const DatabaseRow& query, const DatabaseRow& match,
                                const platform::Pose& T_match_query_vehicle) const;
  std::string heading_conflict(const KeyframeRef& query, const KeyframeRef& match,
                               const platform::Pose& T_match_query_vehicle) const;

  VerificationOptions options_;
  std::uint32_t session_;
  std::optional<VerifiedClosure> last_verified_;
};

}  // namespace retrace::pipeline
