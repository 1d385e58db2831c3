// The rule that keeps look-alikes out of opposite-direction closures (docs/verification.md, "No
// look-alikes"). A check that verifies an opposite view (the structure beside the road, the road
// surface) gives a hypothesis: where the query vehicle is, in the odometry frame of the session it
// matched. One hypothesis is never enough: a forest repeats its look and a road its texture. A
// hypothesis is accepted when independent evidence agrees with it:
//   - a second hypothesis that agrees (the pose dead reckoning carries from one to the other
//     within agree_abs_m + agree_rel x travel and agree_yaw_deg): another check of the same keyframe,
//     or a check of a later keyframe within confirm_m of travel. Two road-surface hypotheses do
//     not confirm each other: a texture that repeats every few metres gives a look-alike that
//     recedes with the drive as consistently as the truth does;
//   - or an accepted closure within track_m of travel that it agrees with (the drive goes on along
//     the same revisit).
// A hypothesis that contradicts an accepted closure within track_m is refused; one no second check
// confirms within confirm_m is refused when it lapses. Every hypothesis gets exactly one verdict.
//
// Thread-safety: none; the match stage owns one.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/confidence_sharing.h"
#include "platform/config.h"
#include "platform/planar_pose.h"
#include "platform/result.h"

namespace retrace::pipeline {

struct OppositeEvidenceOptions {
  double confirm_m = 6.0;      // query travel within which a held hypothesis must be confirmed
  double track_m = 20.0;       // query travel an accepted closure vouches for (or against) later ones
  double agree_abs_m = 1.0;    // two hypotheses agree within this, plus ...
  double agree_rel = 0.05;     // ... this share of the query travel between them
  double agree_yaw_deg = 5.0;  // and this in heading
};

platform::Status load_options(const platform::ConfigTable& table, OppositeEvidenceOptions& options);
std::string describe(const OppositeEvidenceOptions& options);

struct OppositeHypothesis {
  Candidate candidate;
  std::string source;                   // "structure" or "ground"
  platform::PlanarPose query_odometry;  // the query vehicle, dead reckoned, in its own session's frame
  // Where the check puts the query vehicle in the matched session's odometry frame:
  // odometry(match) * T_match_query.
  platform::PlanarPose located;
};

struct EvidenceVerdict {
  OppositeHypothesis hypothesis;
  bool accepted = false;
  std::string reason;
};

class OppositeEvidence {
 public:
  explicit OppositeEvidence(const OppositeEvidenceOptions& options) : options_(options) {}

  // What the opposite checks of one query keyframe found: the best check's hypothesis, if any, and
  // another check's of the same keyframe, if that verified too. Returns every verdict this settles,
  // held hypotheses of earlier keyframes first; the keyframe's own hypothesis, if not settled, is held.
  std::vector<EvidenceVerdict> offer(double query_s_m, std::optional<OppositeHypothesis> hypothesis,
                                     std::optional<OppositeHypothesis> second = std::nullopt);
  // The end of the run: what is still held lapses.
  std::vector<EvidenceVerdict> finish();

  // Whether `later` agrees with `earlier`: dead reckoning from one query to the other carries
  // earlier's location onto later's.
  bool agree(const OppositeHypothesis& earlier, const OppositeHypothesis& later) const;
  // Whether an accepted closure within track_m vouches for `h` (offer would accept it at once):
  // of several hypotheses of one keyframe, the match stage offers one the track agrees with.
  bool tracking_agrees(double query_s_m, const OppositeHypothesis& h) const;

 private:
  struct Offset {
    double m = 0, deg = 0;   // how far later's location is from where earlier's carries it
    double tolerance_m = 0;  // agree_abs_m + agree_rel x the travel between them
  };
  Offset offset(const OppositeHypothesis& earlier, const OppositeHypothesis& later) const;
  static bool independent(const OppositeHypothesis& a, const OppositeHypothesis& b) {
    return a.source != "ground" || b.source != "ground";
  }
  void lapse_before(double query_s_m, std::vector<EvidenceVerdict>& out);
  void accept(OppositeHypothesis h, std::string reason, std::vector<EvidenceVerdict>& out);

  OppositeEvidenceOptions options_;
  std::vector<OppositeHypothesis> held_;  // oldest first
  std::optional<OppositeHypothesis> last_accepted_;
};

}  // namespace retrace::pipeline
