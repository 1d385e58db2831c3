#include "pipeline/candidate_sources.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>

namespace retrace::pipeline {

std::vector<ViewCandidate> descriptor_candidates(const KeyframeDatabase& database,
                                                 std::span<const QueryView> views, const SearchFilter& filter,
                                                 int per_view, double tau) {
  std::vector<ViewCandidate> hits;
  for (std::size_t v = 0; v < views.size(); ++v) {
    for (const auto& hit : database.search(views[v].descriptor, per_view, filter)) hits.push_back({v, hit});
  }
  std::erase_if(hits, [&](const ViewCandidate& h) { return h.hit.score() < tau; });
  std::ranges::stable_sort(
      hits, [](const ViewCandidate& a, const ViewCandidate& b) { return a.hit.score() > b.hit.score(); });
  return hits;
}

platform::PlanarPose DeadReckoning::advance(double s_m, double yaw_rad) {
  platform::PlanarPose pose{0, 0, yaw_rad};
  if (last_) {
    const double mid = last_->pose.yaw_rad + 0.5 * platform::wrap_angle(yaw_rad - last_->pose.yaw_rad);
    pose.x = last_->pose.x + (s_m - last_->s_m) * std::cos(mid);
    pose.y = last_->pose.y + (s_m - last_->s_m) * std::sin(mid);
  }
  last_ = Last{s_m, pose};
  return pose;
}

std::vector<ViewCandidate> tracked_candidates(const VerifiedClosure& last, const KeyframeRef& query,
                                              const KeyframeDatabase& database,
                                              std::span<const QueryView> views, double window_m, double tol_m,
                                              double exclude_recent_m) {
  std::vector<ViewCandidate> out;
  const double travelled = query.s_m - last.query.s_m;
  if (window_m <= 0 || last.query.session != query.session || travelled < 0 || travelled > window_m)
    return out;
  // An opposite pass recedes along the matched session while the query advances.
  const bool receding = std::cos(last.yaw_rad) < 0;
  const double predicted = last.match.s_m + (receding ? -travelled : travelled);
  const double recent_from = query.s_m - exclude_recent_m;
  std::vector<std::pair<double, std::size_t>> near;  // |s - predicted|, row
  for (std::size_t row = 0; row < database.size(); ++row) {
    const auto& info = database.info(row);
    if (info.session != last.match.session || std::abs(info.s_m - predicted) > tol_m) continue;
    if (info.session == query.session && info.s_m > recent_from) continue;
    near.emplace_back(std::abs(info.s_m - predicted), row);
  }
  std::ranges::sort(near);
  for (const auto& [offset, row] : near) {
    for (std::size_t v = 0; v < views.size(); ++v)
      out.push_back({v, database.score_row(views[v].descriptor, row)});
  }
  return out;
}

namespace {
// Views that cannot overlap even at the edge of the window are no candidates: same-facing ones
// farther than the view-overlap rule's 5 m, opposite ones beyond what a local map spans.
constexpr double kSameOverlapM = 5.0, kOppositeOverlapM = 12.0;
}  // namespace

void RowIndex::add(std::size_t row, const DatabaseRow& r) {
  if (!r.odometry) return;
  cells_[{r.ref.session, static_cast<std::int64_t>(std::floor(r.odometry->x / cell_m_)),
          static_cast<std::int64_t>(std::floor(r.odometry->y / cell_m_))}]
      .push_back(row);
  ++rows_;
}

void RowIndex::near(std::uint32_t session, const Eigen::Vector2d& centre, double radius_m,
                    std::vector<std::size_t>& out) const {
  const auto lo_x = static_cast<std::int64_t>(std::floor((centre.x() - radius_m) / cell_m_));
  const auto hi_x = static_cast<std::int64_t>(std::floor((centre.x() + radius_m) / cell_m_));
  const auto lo_y = static_cast<std::int64_t>(std::floor((centre.y() - radius_m) / cell_m_));
  const auto hi_y = static_cast<std::int64_t>(std::floor((centre.y() + radius_m) / cell_m_));
  for (std::int64_t cx = lo_x; cx <= hi_x; ++cx) {
    for (std::int64_t cy = lo_y; cy <= hi_y; ++cy) {
      if (auto found = cells_.find({session, cx, cy}); found != cells_.end())
        out.insert(out.end(), found->second.begin(), found->second.end());
    }
  }
}

void PosePrior::anchor(const DatabaseRow& query, const DatabaseRow& match,
                       const platform::Pose& T_match_query_vehicle) {
  if (!query.odometry || !match.odometry) return;
  const platform::PlanarPose corrected =
      *match.odometry * platform::PlanarPose::from_pose(T_match_query_vehicle);
  if (anchors_.size() == kAnchors) anchors_.erase(anchors_.begin());
  anchors_.push_back(
      Anchor{match.ref.session, query.ref.s_m, match.ref.s_m, corrected * query.odometry->inverse()});
}

std::vector<PriorCandidate> PosePrior::candidates(const DatabaseRow& query, std::span<const DatabaseRow> rows,
                                                  const RigCameras& rig, bool opposite,
                                                  double exclude_recent_m, bool earlier_sessions_only,
                                                  const RowIndex* index) const {
  std::vector<PriorCandidate> out;
  const int wanted = opposite ? options_.opposite_candidates : options_.same_candidates;
  const RigCamera* query_camera = rig.camera(query.ref.camera);
  if (!options_.enabled || wanted <= 0 || !query.odometry || query_camera == nullptr) return out;
  const double query_axis_on_vehicle = axis_yaw(*query_camera);
  struct Placed {
    double cost;
    PriorCandidate candidate;
    double s_m;
  };
  std::vector<Placed> placed;
  // Which rows to look at: every row, or with an index the rows near each position the prior may
  // predict (dead reckoning alone in the session, and each anchor's correction in its session): a
  // row the loop below takes is within max_radius_m + what a view reaches + opposite_ahead_m of the
  // prediction its best anchor makes.
  std::vector<std::size_t> look_at;
  if (index != nullptr) {
    const double reach = options_.max_radius_m + kOppositeOverlapM + options_.opposite_ahead_m;
    if (!earlier_sessions_only) index->near(query.ref.session, query.odometry->translation(), reach, look_at);
    for (const Anchor& a : anchors_) {
      if (earlier_sessions_only && a.match_session == query.ref.session) continue;
      index->near(a.match_session, (a.correction * *query.odometry).translation(), reach, look_at);
    }
    std::ranges::sort(look_at);
    look_at.erase(std::unique(look_at.begin(), look_at.end()), look_at.end());
  }
  const std::size_t count = index != nullptr ? look_at.size() : rows.size();
  for (std::size_t i = 0; i < count; ++i) {
    const std::size_t row = index != nullptr ? look_at[i] : i;
    if (row >= rows.size()) continue;
    const DatabaseRow& r = rows[row];
    const bool own_session = r.ref.session == query.ref.session;
    if (!r.odometry || (own_session && (earlier_sessions_only || r.ref.s_m > query.ref.s_m - exclude_recent_m)))
      continue;
    const RigCamera* match_camera = rig.camera(r.ref.camera);
    if (match_camera == nullptr) continue;
    // The anchor that knows this row best: the least travel between it and the two keyframes
    // (none: dead reckoning alone, over the travel between them, within the session; another
    // session's odometry frame is unrelated to this one's until a closure ties them).
    double travel = own_session ? std::abs(query.ref.s_m - r.ref.s_m) : std::numeric_limits<double>::infinity();
    const Anchor* best = nullptr;
    for (const Anchor& a : anchors_) {
      if (a.match_session != r.ref.session) continue;
      const double t = std::abs(query.ref.s_m - a.query_s_m) + std::abs(r.ref.s_m - a.match_s_m);
      if (t < travel) {
        travel = t;
        best = &a;
      }
    }
    if (!own_session && best == nullptr) continue;
    const platform::PlanarPose predicted =
        best != nullptr ? best->correction * *query.odometry : *query.odometry;
    // Which way the two cameras look, by odometry: opposite checks want views that face each other.
    const double between = std::abs(platform::wrap_angle(predicted.yaw_rad + query_axis_on_vehicle -
                                                         (r.odometry->yaw_rad + axis_yaw(*match_camera))));
    if (opposite ? between < 2 * M_PI / 3 : between > M_PI / 3) continue;
    const double radius = options_.abs_m + options_.rel * travel;
    if (radius > options_.max_radius_m) continue;
    const platform::PlanarPose T_match_query = r.odometry->inverse() * predicted;
    // Facing each other, the match vehicle is best opposite_ahead_m ahead of the query; facing the
    // same way, as close as can be.
    const double cost =
        opposite
            ? (T_match_query.inverse().translation() - Eigen::Vector2d(options_.opposite_ahead_m, 0)).norm()
            : T_match_query.translation().norm();
    if (cost > radius + (opposite ? kOppositeOverlapM : kSameOverlapM)) continue;
    const double yaw_tol = (options_.yaw_abs_deg + options_.yaw_rel_deg_per_m * travel) * M_PI / 180.0;
    placed.push_back({cost, {row, T_match_query, radius, yaw_tol, radius <= options_.relaxed_max_radius_m}, r.ref.s_m});
  }
  std::ranges::stable_sort(placed, [](const Placed& a, const Placed& b) { return a.cost < b.cost; });
  // Neighbouring keyframes hold nearly the same local map: candidates at least 4 m of travel apart.
  constexpr double kSpacingM = 4.0;
  std::vector<double> taken;
  for (const Placed& p : placed) {
    if (static_cast<int>(out.size()) >= wanted) break;
    if (std::ranges::any_of(taken, [&](double s) { return std::abs(s - p.s_m) < kSpacingM; })) continue;
    taken.push_back(p.s_m);
    out.push_back(p.candidate);
  }
  return out;
}

}  // namespace retrace::pipeline
