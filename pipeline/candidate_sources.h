// Where loop-closure candidates come from (docs/verification.md, "Candidates"). Three sources, each
// a small class with its own options and state:
//   - the place descriptor: the query views' nearest keyframes (the paper's retrieval);
//   - loop tracking: after a verified closure, the keyframes odometry predicts for the next queries;
//   - the pose prior: where dead reckoning, corrected by the last accepted metric closure, puts the
//     query vehicle, with an uncertainty that grows with the distance travelled since; every
//     keyframe of the session inside it whose view should overlap the query's is a candidate,
//     whatever its descriptor says. Opposite views look alike to no descriptor (docs/results.md),
//     so this is where the opposite checks get their candidates.
//
// Thread-safety: none; the match stage owns one of each and calls them from its thread.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <tuple>
#include <vector>

#include "pipeline/keyframe_database.h"
#include "pipeline/match_rows.h"
#include "platform/config.h"
#include "platform/planar_pose.h"
#include "platform/result.h"

namespace retrace::pipeline {

// The descriptor's candidates: each view's `per_view` nearest rows, those scoring at least `tau`,
// best score first across views (one view keeps the database's order).
std::vector<ViewCandidate> descriptor_candidates(const KeyframeDatabase& database,
                                                 std::span<const QueryView> views, const SearchFilter& filter,
                                                 int per_view, double tau);

// Integrates keyframes' travelled distance along their odometry heading into planar poses in the
// session's odometry frame: between keyframes a couple of metres apart, the chord at the mean heading.
class DeadReckoning {
 public:
  platform::PlanarPose advance(double s_m, double yaw_rad);

 private:
  struct Last {
    double s_m;
    platform::PlanarPose pose;
  };
  std::optional<Last> last_;
};

// A verified closure between two vehicle poses, as the heading check and loop tracking read it.
struct VerifiedClosure {
  KeyframeRef query, match;
  double yaw_rad = 0;  // heading of the query vehicle in the match vehicle's frame
};

// Loop tracking (docs/verification.md): for `window_m` of query travel after a verified closure in
// this session, the database rows of the closure's matched session within `tol_m` of where it and
// odometry put the query's match (receding along the matched session for an opposite pass),
// nearest first, every query view against each.
std::vector<ViewCandidate> tracked_candidates(const VerifiedClosure& last, const KeyframeRef& query,
                                              const KeyframeDatabase& database,
                                              std::span<const QueryView> views, double window_m, double tol_m,
                                              double exclude_recent_m);

// The database rows by where their vehicle was: per session, a grid of `cell_m` squares over their
// dead-reckoned positions, so that the pose prior looks at the rows near where it puts the vehicle,
// not at every row of a map that grows over a season (issue 31). Rows without a dead-reckoned pose
// are not indexed (the prior cannot place them anyway).
class RowIndex {
 public:
  explicit RowIndex(double cell_m = 16.0) : cell_m_(cell_m) {}
  void add(std::size_t row, const DatabaseRow& r);
  // Appends the rows of `session` whose cell touches the square of half-width `radius_m` about
  // `centre` (a superset of the rows within `radius_m`), in the order they were added.
  void near(std::uint32_t session, const Eigen::Vector2d& centre, double radius_m, std::vector<std::size_t>& out) const;
  std::size_t rows() const { return rows_; }

 private:
  using Cell = std::tuple<std::uint32_t, std::int64_t, std::int64_t>;  // session, column, row
  double cell_m_;
  std::map<Cell, std::vector<std::size_t>> cells_;
  std::size_t rows_ = 0;
};

// A candidate from the pose prior: a database row and where the prior expects the query vehicle
// in that row's vehicle frame, with how sure it is.
struct PriorCandidate {
  std::size_t row = 0;
  platform::PlanarPose T_match_query;  // vehicle frames
  double radius_m = 0;
  double yaw_tol_rad = 0;
  // The window is at most relaxed_max_radius_m (an accepted closure a few metres back anchors it):
  // then it is evidence of its own, and the verifiers need fewer inliers inside it.
  bool tight = false;
};

class PosePrior {
 public:
  explicit PosePrior(const PosePriorOptions& options) : options_(options) {}

  // An accepted metric closure of a query of this session to a keyframe of this session or of an
  // earlier one (read from the map with its dead-reckoned pose): from now on the query's pose is
  // dead reckoning corrected by it, in the match session's odometry frame, for the keyframes near
  // its match. The last kAnchors closures are kept: on a third pass one ties the query to the first
  // pass, another to the second, and each row takes the anchor of its session that knows it best
  // (the least travel between). Rows of an earlier session no closure tied are no candidates.
  void anchor(const DatabaseRow& query, const DatabaseRow& match,
              const platform::Pose& T_match_query_vehicle);

  // The rows of this session, and of the earlier sessions an anchor tied to it, that the prior puts
  // inside its uncertainty and whose views face the
  // query's way (`opposite` false) or back at it (`opposite` true), best placed first, at most the
  // options' count, the last `exclude_recent_m` of travel left out.
  // `earlier_sessions_only`: none of the query's own session. With `index` (of `rows`) only the rows
  // near the positions the prior predicts are looked at; the result is the same as without.
  std::vector<PriorCandidate> candidates(const DatabaseRow& query, std::span<const DatabaseRow> rows,
                                         const RigCameras& rig, bool opposite, double exclude_recent_m,
                                         bool earlier_sessions_only = false, const RowIndex* index = nullptr) const;

  const PosePriorOptions& options() const { return options_; }

 private:
  struct Anchor {
    std::uint32_t match_session = 0;
    double query_s_m = 0;
    double match_s_m = 0;
    platform::PlanarPose correction;  // corrected = correction * dead reckoned
  };
  static constexpr std::size_t kAnchors = 16;
  PosePriorOptions options_;
  std::vector<Anchor> anchors_;  // oldest first
};

}  // namespace retrace::pipeline
