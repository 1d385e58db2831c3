#include "pipeline/confidence_sharing.h"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

#include "platform/config_check.h"

namespace retrace::pipeline {
namespace {
constexpr std::size_t kLocalisedHistory = 64;
}

platform::Status load_options(const platform::ConfigTable& table, ConfidenceOptions& options) {
  if (auto s = table.reject_unknown({"tau", "tau_strong", "neighbours", "min_agree", "neighbour_window_m",
                                     "tol_abs_m", "tol_rel", "max_tentative", "relocalise_support"});
      !s) {
    return s;
  }
  for (auto status : {table.get("tau", options.tau), table.get("tau_strong", options.tau_strong),
                      table.get("neighbours", options.neighbours), table.get("min_agree", options.min_agree),
                      table.get("neighbour_window_m", options.neighbour_window_m),
                      table.get("tol_abs_m", options.tol_abs_m), table.get("tol_rel", options.tol_rel),
                      table.get("max_tentative", options.max_tentative),
                      table.get("relocalise_support", options.relocalise_support)}) {
    if (!status) return status;
  }
  if (auto s =
          platform::expect_value(table, options.tau_strong >= options.tau, "tau_strong", "a value >= tau");
      !s)
    return s;
  if (auto s = platform::expect_value(table, options.neighbours >= 1, "neighbours", "an integer >= 1"); !s)
    return s;
  if (auto s = platform::expect_value(table, options.min_agree >= 1, "min_agree", "an integer >= 1"); !s)
    return s;
  if (auto s = platform::expect_value(table, options.neighbour_window_m > 0, "neighbour_window_m",
                                      "a positive distance");
      !s)
    return s;
  if (auto s = platform::expect_value(table, options.tol_abs_m >= 0, "tol_abs_m", "a distance >= 0"); !s)
    return s;
  if (auto s = platform::expect_value(table, options.tol_rel >= 0, "tol_rel", "a ratio >= 0"); !s) return s;
  if (auto s = platform::expect_value(table, options.relocalise_support >= 0, "relocalise_support",
                                      "an integer >= 0 (0: never)");
      !s) {
    return s;
  }
  return platform::expect_value(table, options.max_tentative >= 1, "max_tentative", "an integer >= 1");
}

std::string describe(const ConfidenceOptions& o) {
  return fmt::format(
      "confidence: tau={} tau_strong={} neighbours={} min_agree={} neighbour_window_m={} tol_abs_m={} "
      "tol_rel={} max_tentative={} relocalise_support={}",
      o.tau, o.tau_strong, o.neighbours, o.min_agree, o.neighbour_window_m, o.tol_abs_m, o.tol_rel,
      o.max_tentative, o.relocalise_support);
}

std::string_view to_string(Direction direction) {
  switch (direction) {
    case Direction::kSame: return "same";
    case Direction::kOpposite: return "opposite";
    default: return "unknown";
  }
}

std::string_view to_string(Verdict verdict) {
  switch (verdict) {
    case Verdict::kAccepted: return "accepted";
    case Verdict::kTentative: return "tentative";
    default: return "rejected";
  }
}

ConfidenceSharing::Comparison ConfidenceSharing::compare(const Candidate& c, const Localised& n) const {
  Comparison result;
  const double ds_q = c.query_s - n.candidate.query_s;
  if (c.match_session != n.candidate.match_session || ds_q <= 0 || ds_q > options_.neighbour_window_m) {
    return result;
  }
  result.comparable = true;
  const double ds_m = c.match_s - n.candidate.match_s;
  const double error = std::abs(ds_q - std::abs(ds_m));
  const double tolerance = options_.tol_abs_m + options_.tol_rel * ds_q;
  Direction implied = Direction::kUnknown;
  if (std::abs(ds_m) >= options_.tol_abs_m) implied = ds_m > 0 ? Direction::kSame : Direction::kOpposite;
  const bool direction_agrees =
      implied == Direction::kUnknown || n.direction == Direction::kUnknown || implied == n.direction;
  result.agrees = error <= tolerance && direction_agrees;
  result.implied = implied;
  result.direction = implied != Direction::kUnknown ? implied : n.direction;
  if (!result.agrees) {
    if (error > tolerance) {
      result.detail = fmt::format(
          "contradicts query {} -> keyframe {}: travelled {:.1f} m since, but the matches are {:.1f} m apart "
          "(tolerance {:.1f} m)",
          n.candidate.query, n.candidate.match, ds_q, std::abs(ds_m), tolerance);
    } else {
      result.detail = fmt::format("contradicts query {} -> keyframe {}: direction {} against its {}",
                                  n.candidate.query, n.candidate.match, to_string(implied), to_string(n.direction));
    }
  }
  return result;
}

void ConfidenceSharing::remember(const Candidate& candidate, Direction direction) {
  localised_.push_back({candidate, direction});
  if (localised_.size() > kLocalisedHistory) localised_.pop_front();
}

void ConfidenceSharing::forget_rejected_before(double query_s) {
  while (!rejected_.empty() &&
         (query_s - rejected_.front().query_s > options_.neighbour_window_m || rejected_.size() > kLocalisedHistory)) {
    rejected_.pop_front();
  }
}

void ConfidenceSharing::expire_before(double query_s, std::vector<Decision>& out) {
  forget_rejected_before(query_s);
  while (!tentative_.empty() && query_s - tentative_.front().candidate.query_s > options_.neighbour_window_m) {
    out.push_back({tentative_.front().candidate, Verdict::kRejected, Direction::kUnknown,
                   fmt::format("tentative expired: no consistent follower within {:.0f} m",
                               options_.neighbour_window_m)});
    tentative_.pop_front();
  }
}

ConfidenceSharing::Run ConfidenceSharing::relocalising_run(const Candidate& candidate, int contradicting) const {
  Run same{Direction::kSame, {}};
  Run opposite{Direction::kOpposite, {}};
  if (options_.relocalise_support == 0) return {};
  for (const Candidate& r : rejected_) {
    const Comparison cmp = compare(candidate, Localised{r, Direction::kUnknown});
    if (!cmp.comparable || !cmp.agrees) continue;
    if (cmp.implied == Direction::kSame) same.members.push_back(r);
    if (cmp.implied == Direction::kOpposite) opposite.members.push_back(r);
  }
  const Run& best = same.members.size() >= opposite.members.size() ? same : opposite;
  const auto support = static_cast<int>(best.members.size());
  if (support < options_.relocalise_support || support < contradicting) return {};
  return best;
}

std::vector<Decision> ConfidenceSharing::advance(double query_s) {
  std::vector<Decision> out;
  expire_before(query_s, out);
  return out;
}

std::vector<Decision> ConfidenceSharing::finish() {
  std::vector<Decision> out;
  for (const Localised& t : tentative_) {
    out.push_back({t.candidate, Verdict::kRejected, Direction::kUnknown, "tentative at end of run: never confirmed"});
  }
  tentative_.clear();
  return out;
}

std::vector<Decision> ConfidenceSharing::verified(const Candidate& candidate, std::string reason,
                                                  Direction direction) {
  std::vector<Decision> out;
  expire_before(candidate.query_s, out);
  out.push_back({candidate, Verdict::kAccepted, direction, std::move(reason)});
  remember(candidate, direction);
  return out;
}

void ConfidenceSharing::revoke(const Candidate& candidate) {
  std::erase_if(localised_, [&](const Localised& l) {
    return l.candidate.query == candidate.query && l.candidate.match == candidate.match &&
           l.candidate.match_session == candidate.match_session;
  });
}

std::vector<Decision> ConfidenceSharing::judge(const Candidate& candidate) {
  std::vector<Decision> out;
  expire_before(candidate.query_s, out);
  if (candidate.score < options_.tau) {
    out.push_back({candidate, Verdict::kRejected, Direction::kUnknown,
                   fmt::format("score {:.3f} below tau {:.3f}", candidate.score, options_.tau)});
    return out;
  }

  // Confirms the tentative candidates that agree with an accepted one (they are older queries).
  // Only a pair whose matches moved apart says the two are one pass: a follower matched to the same
  // keyframe as a tentative one (a keyframe many queries resemble) confirms nothing. Those confirmed
  // together must also agree with each other, newest first, in one direction.
  auto confirm_tentatives = [&](const Candidate& accepted, Direction& direction) {
    std::vector<Localised> confirmed;  // newest first
    for (auto it = tentative_.rbegin(); it != tentative_.rend(); ++it) {
      const Comparison cmp = compare(accepted, *it);
      if (!cmp.comparable || !cmp.agrees || cmp.implied == Direction::kUnknown) continue;
      if (direction != Direction::kUnknown && cmp.implied != direction) continue;
      const bool consistent = std::ranges::all_of(confirmed, [&](const Localised& newer) {
        const Comparison c = compare(newer.candidate, *it);
        return !c.comparable || c.agrees;
      });
      if (!consistent) continue;
      direction = cmp.implied;
      confirmed.push_back({it->candidate, cmp.implied});
    }
    for (auto it = confirmed.rbegin(); it != confirmed.rend(); ++it) {
      out.push_back({it->candidate, Verdict::kAccepted, it->direction,
                     fmt::format("confirmed by follower query {}", accepted.query)});
      remember(it->candidate, it->direction);
      std::erase_if(tentative_, [&](const Localised& t) { return t.candidate.query == it->candidate.query; });
    }
  };

  // The most recent localised queries within the window, compared with the candidate.
  int consulted = 0;
  int agree = 0;
  int contradict = 0;
  int same = 0;
  int opposite = 0;
  std::string first_contradiction;
  for (auto it = localised_.rbegin(); it != localised_.rend() && consulted < options_.neighbours; ++it) {
    const Comparison cmp = compare(candidate, *it);
    if (!cmp.comparable) continue;
    ++consulted;
    if (cmp.agrees) {
      ++agree;
      same += cmp.direction == Direction::kSame;
      opposite += cmp.direction == Direction::kOpposite;
    } else {
      ++contradict;
      if (first_contradiction.empty()) first_contradiction = cmp.detail;
    }
  }

  if (consulted > 0) {
    const int needed = std::min(options_.min_agree, consulted);
    if (agree >= needed && agree > contradict) {
      Direction direction = same > opposite ? Direction::kSame
                            : opposite > same ? Direction::kOpposite
                                              : Direction::kUnknown;
      confirm_tentatives(candidate, direction);
      out.push_back({candidate, Verdict::kAccepted, direction,
                     fmt::format("agrees with {} of {} localised neighbours", agree, consulted)});
      remember(candidate, direction);
    } else if (auto run = relocalising_run(candidate, contradict); run.direction != Direction::kUnknown) {
      // The neighbours are outvoted: their hypothesis is dropped and the run becomes the neighbours.
      localised_.clear();
      for (const Candidate& member : run.members) remember(member, run.direction);
      out.push_back({candidate, Verdict::kAccepted, run.direction,
                     fmt::format("relocalised: agrees ({}) with {} candidates rejected within {:.0f} m, "
                                 "which outvote the neighbours: {}",
                                 to_string(run.direction), run.members.size(), options_.neighbour_window_m,
                                 first_contradiction)});
      remember(candidate, run.direction);
      std::erase_if(rejected_, [&](const Candidate& r) {
        return std::ranges::any_of(run.members, [&](const Candidate& m) { return m.query == r.query; });
      });
    } else {
      out.push_back({candidate, Verdict::kRejected, Direction::kUnknown,
                     fmt::format("{} ({} of {} neighbours disagree)", first_contradiction, contradict, consulted)});
      rejected_.push_back(candidate);
    }
    return out;
  }

  // Bootstrapping: nobody to ask yet.
  Direction direction = Direction::kUnknown;
  const std::size_t before = out.size();
  confirm_tentatives(candidate, direction);
  if (out.size() > before) {
    out.push_back({candidate, Verdict::kAccepted, direction,
                   fmt::format("confirms {} tentative candidate(s)", out.size() - before)});
    remember(candidate, direction);
  } else if (candidate.score >= options_.tau_strong) {
    out.push_back({candidate, Verdict::kAccepted, Direction::kUnknown,
                   fmt::format("score {:.3f} >= tau_strong with no localised neighbours", candidate.score)});
    remember(candidate, Direction::kUnknown);
  } else {
    out.push_back({candidate, Verdict::kTentative, Direction::kUnknown, "no localised neighbours yet: held"});
    tentative_.push_back({candidate, Direction::kUnknown});
    if (static_cast<int>(tentative_.size()) > options_.max_tentative) {
      out.push_back({tentative_.front().candidate, Verdict::kRejected, Direction::kUnknown,
                     "tentative dropped: too many unconfirmed candidates"});
      tentative_.pop_front();
    }
  }
  return out;
}

}  // namespace retrace::pipeline
