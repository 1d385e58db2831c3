// Neighbour confidence sharing (paper III-A): a loop-closure candidate that passes the score
// threshold is accepted only when the recently localised queries agree with it on travelled
// distance. Forests repeat themselves; odometry does not lie by tens of metres over a few keyframes.
//
// The rule (docs/confidence-sharing.md):
//   Neighbours of a candidate (q, m) are the `neighbours` most recent accepted queries q_i whose
//   travelled distance is within `neighbour_window_m` before q, and whose match m_i lies in the same
//   session as m. With Δs_q = s(q) - s(q_i) and Δs_m = s(m) - s(m_i), (q, m) agrees with (q_i, m_i)
//   when
//        | Δs_q - |Δs_m| |  <=  tol_abs_m + tol_rel · Δs_q
//   and the direction — sign of Δs_m against Δs_q: same (+) or opposite (-) pass — equals the
//   neighbour's (a |Δs_m| below tol_abs_m says nothing about direction and is not held against it).
//   Accept when at least min(min_agree, #neighbours) neighbours agree and more agree than
//   contradict; otherwise reject, naming the neighbour it contradicts — unless the candidate
//   relocalises: it agrees, in a known direction, with at least relocalise_support candidates
//   rejected within the window (and with no fewer than the neighbours it contradicts). Then the
//   rejected run is the better-supported hypothesis: the candidate is accepted and that run
//   replaces the localised neighbours, so one wrong early acceptance cannot veto the truth for
//   neighbour_window_m of travel.
//   Bootstrapping, with no neighbours: a score >= tau_strong is accepted alone; any other candidate
//   is held as tentative. A later candidate that agrees with a tentative one in a known direction
//   (the matches moved apart, not just the query) confirms it: both are accepted. A tentative
//   candidate with no consistent follower within neighbour_window_m of travel is rejected as
//   expired.
//
// Thread-safety: none; the match stage owns one instance.
#pragma once

#include <cstdint>
#include <deque>
#include <string>
#include <vector>

#include "platform/config.h"
#include "platform/result.h"

namespace retrace::pipeline {

struct ConfidenceOptions {
  double tau = 0.5;                 // minimum score (cosine similarity of descriptors) for a candidate
  double tau_strong = 0.9;          // a score that is accepted without neighbours
  int neighbours = 3;               // how many recent localised queries are consulted
  int min_agree = 1;                // agreeing neighbours needed (capped by how many there are)
  double neighbour_window_m = 30.0; // neighbours and tentatives older than this (query travel) lapse
  double tol_abs_m = 3.0;
  double tol_rel = 0.25;
  int max_tentative = 8;            // the oldest tentative candidate is expired beyond this
  int relocalise_support = 2;       // rejected candidates that, agreeing, override the neighbours (0: never)
};

// Reads [confidence] keys; unknown keys and out-of-range values are errors naming file and line.
platform::Status load_options(const platform::ConfigTable& table, ConfidenceOptions& options);
std::string describe(const ConfidenceOptions& options);

enum class Direction { kUnknown, kSame, kOpposite };
std::string_view to_string(Direction direction);

struct Candidate {
  std::uint64_t query = 0;        // query keyframe id
  double query_s = 0;             // its travelled distance (m) in the current session
  std::uint64_t match = 0;        // matched keyframe id
  std::uint32_t match_session = 0;
  double match_s = 0;             // the matched keyframe's travelled distance in its session
  double score = 0;
  int query_camera = 0;  // the views that matched (KeyframeInfo::camera)
  int match_camera = 0;
};

enum class Verdict { kAccepted, kRejected, kTentative };
std::string_view to_string(Verdict verdict);

struct Decision {
  Candidate candidate;
  Verdict verdict = Verdict::kRejected;
  Direction direction = Direction::kUnknown;
  std::string reason;
};

class ConfidenceSharing {
 public:
  explicit ConfidenceSharing(ConfidenceOptions options = {}) : options_(options) {}

  // Judges one candidate. Returns its decision, preceded by the decisions it settles on earlier
  // tentative candidates (confirmed or expired) — every candidate gets exactly one final verdict.
  std::vector<Decision> judge(const Candidate& candidate);

  // Tells the rule that the vehicle has reached travelled distance `query_s` (a keyframe without
  // candidates); returns the tentative candidates that expire by it.
  std::vector<Decision> advance(double query_s);

  // Settles what is still tentative at the end of a run (all expire).
  std::vector<Decision> finish();

  // A candidate that geometric verification proved (verification.h): accepted as a same-direction
  // localisation without asking the neighbours, and remembered as a neighbour for later ones.
  // Returns the tentative candidates that expire by it, then its own decision.
  // `direction`: how the vehicle drove, from the verified geometry (a rig's rear view now and front
  // view then verify an opposite pass).
  std::vector<Decision> verified(const Candidate& candidate, std::string reason,
                                 Direction direction = Direction::kSame);

  // Forgets an acceptance that a later check (verification, the sequence check) overruled, so it
  // vouches for no later candidate.
  void revoke(const Candidate& candidate);

  const ConfidenceOptions& options() const { return options_; }

 private:
  struct Localised {
    Candidate candidate;
    Direction direction = Direction::kUnknown;
  };
  struct Comparison {
    bool comparable = false;
    bool agrees = false;
    Direction implied = Direction::kUnknown;    // what this pair alone says (matches moved apart)
    Direction direction = Direction::kUnknown;  // implied, else the neighbour's
    std::string detail;
  };

  struct Run {
    Direction direction = Direction::kUnknown;  // kUnknown: no run outvotes the neighbours
    std::vector<Candidate> members;             // rejected candidates that agree with the new one
  };

  Comparison compare(const Candidate& candidate, const Localised& neighbour) const;
  Run relocalising_run(const Candidate& candidate, int contradicting) const;
  void remember(const Candidate& candidate, Direction direction);
  void expire_before(double query_s, std::vector<Decision>& out);
  void forget_rejected_before(double query_s);

  ConfidenceOptions options_;
  std::deque<Localised> localised_;  // most recent last
  std::deque<Localised> tentative_;  // oldest first
  std::deque<Candidate> rejected_;   // rejected by neighbours within the window, oldest first
};

}  // namespace retrace::pipeline
