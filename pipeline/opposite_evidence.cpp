#include "pipeline/opposite_evidence.h"

#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "platform/config_check.h"

namespace retrace::pipeline {

platform::Status load_options(const platform::ConfigTable& table, OppositeEvidenceOptions& o) {
  if (auto s = table.reject_unknown({"confirm_m", "track_m", "agree_abs_m", "agree_rel", "agree_yaw_deg"});
      !s) {
    return s;
  }
  for (auto status : {table.get("confirm_m", o.confirm_m), table.get("track_m", o.track_m),
                      table.get("agree_abs_m", o.agree_abs_m), table.get("agree_rel", o.agree_rel),
                      table.get("agree_yaw_deg", o.agree_yaw_deg)}) {
    if (!status) return status;
  }
  for (auto s :
       {platform::expect_value(table, o.confirm_m >= 0 && o.confirm_m <= 100, "confirm_m",
                               "a distance 0..100 m"),
        platform::expect_value(table, o.track_m >= 0 && o.track_m <= 500, "track_m", "a distance 0..500 m"),
        platform::expect_value(table, o.agree_abs_m > 0 && o.agree_abs_m <= 20, "agree_abs_m",
                               "a distance 0..20 m"),
        platform::expect_value(table, o.agree_rel >= 0 && o.agree_rel <= 1, "agree_rel",
                               "a share of the travel 0..1"),
        platform::expect_value(table, o.agree_yaw_deg > 0 && o.agree_yaw_deg <= 90, "agree_yaw_deg",
                               "an angle 0..90 deg")}) {
    if (!s) return s;
  }
  return {};
}

std::string describe(const OppositeEvidenceOptions& o) {
  return fmt::format(
      "opposite closures need a second check within {} m (or an accepted closure within {} m) that agrees "
      "within {} m + {} x travel and {} deg",
      o.confirm_m, o.track_m, o.agree_abs_m, o.agree_rel, o.agree_yaw_deg);
}

OppositeEvidence::Offset OppositeEvidence::offset(const OppositeHypothesis& earlier,
                                                  const OppositeHypothesis& later) const {
  const platform::PlanarPose carried =
      earlier.located * earlier.query_odometry.inverse() * later.query_odometry;
  const double travel = std::abs(later.candidate.query_s - earlier.candidate.query_s);
  return {(carried.translation() - later.located.translation()).norm(),
          std::abs(platform::wrap_angle(carried.yaw_rad - later.located.yaw_rad)) * 180.0 / M_PI,
          options_.agree_abs_m + options_.agree_rel * travel};
}

bool OppositeEvidence::agree(const OppositeHypothesis& earlier, const OppositeHypothesis& later) const {
  if (earlier.candidate.match_session != later.candidate.match_session) return false;
  const Offset o = offset(earlier, later);
  return o.m <= o.tolerance_m && o.deg <= options_.agree_yaw_deg;
}

bool OppositeEvidence::tracking_agrees(double query_s_m, const OppositeHypothesis& h) const {
  return last_accepted_ && query_s_m - last_accepted_->candidate.query_s <= options_.track_m &&
         agree(*last_accepted_, h);
}

void OppositeEvidence::accept(OppositeHypothesis h, std::string reason, std::vector<EvidenceVerdict>& out) {
  last_accepted_ = h;
  out.push_back({std::move(h), true, std::move(reason)});
}

void OppositeEvidence::lapse_before(double query_s_m, std::vector<EvidenceVerdict>& out) {
  while (!held_.empty() && held_.front().candidate.query_s < query_s_m) {
    out.push_back(
        {std::move(held_.front()), false,
         fmt::format("opposite-direction closure not confirmed: no second check agreed with it within "
                     "{} m of travel",
                     options_.confirm_m)});
    held_.erase(held_.begin());
  }
}

std::vector<EvidenceVerdict> OppositeEvidence::offer(double query_s_m, std::optional<OppositeHypothesis> h,
                                                     std::optional<OppositeHypothesis> second) {
  std::vector<EvidenceVerdict> out;
  lapse_before(query_s_m - options_.confirm_m, out);
  if (last_accepted_ && query_s_m - last_accepted_->candidate.query_s > options_.track_m)
    last_accepted_.reset();
  if (!h) return out;
  if (last_accepted_) {
    const std::uint64_t by = last_accepted_->candidate.query;
    const double back = query_s_m - last_accepted_->candidate.query_s;
    if (agree(*last_accepted_, *h)) {
      std::string reason =
          fmt::format("verified: {}, agrees with the opposite closure of keyframe {} ({:.1f} m back)",
                      h->source, by, back);
      accept(std::move(*h), std::move(reason), out);
    } else {
      const Offset o = offset(*last_accepted_, *h);
      std::string reason = fmt::format(
          "{} check contradicts the opposite closure of keyframe {} ({:.1f} m back): {:.2f} m and {:.1f} deg "
          "from where that closure and dead reckoning put the query (agree within {:.2f} m and {} deg)",
          h->source, by, back, o.m, o.deg, o.tolerance_m, options_.agree_yaw_deg);
      out.push_back({std::move(*h), false, std::move(reason)});
    }
    return out;
  }
  if (second && independent(*h, *second) && agree(*h, *second)) {
    std::string reason = fmt::format("verified: {}, and the {} check agrees", h->source, second->source);
    accept(std::move(*h), std::move(reason), out);
    return out;
  }
  for (std::size_t i = 0; i < held_.size(); ++i) {
    if (!independent(held_[i], *h) || !agree(held_[i], *h)) continue;
    // Confirmed: the held hypothesis first (its keyframe came first), then this one; the others
    // held before it disagree with both and are refused.
    OppositeHypothesis confirmed = std::move(held_[i]);
    const std::uint64_t confirmed_query = confirmed.candidate.query;
    const std::string confirmed_source = confirmed.source;
    for (std::size_t j = 0; j < held_.size(); ++j) {
      if (j == i) continue;
      out.push_back(
          {std::move(held_[j]), false,
           fmt::format("opposite-direction closure contradicted: the closures of keyframes {} and {} "
                       "agree with each other and not with it",
                       confirmed_query, h->candidate.query)});
    }
    held_.clear();
    const std::uint64_t later_query = h->candidate.query;
    const std::string later_source = h->source;
    accept(std::move(confirmed),
           fmt::format("verified: {}, confirmed by the {} check of keyframe {}", confirmed_source,
                       later_source, later_query),
           out);
    std::string reason = fmt::format("verified: {}, agrees with the {} check of keyframe {}", later_source,
                                     confirmed_source, confirmed_query);
    accept(std::move(*h), std::move(reason), out);
    return out;
  }
  held_.push_back(std::move(*h));
  return out;
}

std::vector<EvidenceVerdict> OppositeEvidence::finish() {
  std::vector<EvidenceVerdict> out;
  lapse_before(std::numeric_limits<double>::infinity(), out);
  return out;
}

}  // namespace retrace::pipeline
