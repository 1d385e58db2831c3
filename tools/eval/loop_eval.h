// `retrace eval loop EVENTS.jsonl RECORDING` without the command line: reads a replay's events
// (docs/events.md) and scores its loop-closure candidates against the recording's ground truth —
// the paper's outcome categories per query keyframe (its causal loop-closure figures) and precision
// and recall by direction, before (every candidate) and after (accepted only) neighbour confidence
// sharing — and, for accepted closures, both levels of tools/eval/closure_truth.h: the view-overlap
// rule and the pose rule. Definitions in docs/evaluation.md.
#pragma once

#include <array>
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/recording/recording.h"
#include "pipeline/events.h"
#include "platform/geometry.h"
#include "platform/result.h"
#include "tools/eval/closure_truth.h"

namespace retrace::tools::eval {

// The events evaluation needs, in file order. `keyframes` are the `keyframe` events (may be empty:
// older logs and UDP captures carry only loop closures); other event types are skipped.
struct EventLog {
  std::vector<pipeline::KeyframeRef> keyframes;
  // Parallel to keyframes: the cameras of further views of each keyframe (a rig, `views`; empty
  // for one camera and older logs).
  std::vector<std::vector<int>> keyframe_views;
  std::vector<pipeline::LoopClosureEvent> loop_closures;
  std::vector<int> loop_closure_lines;  // 1-based line of each loop closure, for messages
  // Parallel to loop_closures: the event's `view_direction` (kUnknown when absent, older logs).
  std::vector<pipeline::Direction> view_directions;
};
// Parses JSON Lines; blank lines are skipped. Errors read "<source>:<line>: field '<name>': expected
// ...". Unknown fields are ignored (the schema may grow, docs/events.md). The optional
// `pose_source` ("pnp", "essential", "regressor", "none"; "none" is stored as "") and
// `view_direction` ("same", "opposite", "unknown") are read when present.
platform::Result<EventLog> parse_event_log(std::string_view text, const std::string& source);

// What `eval loop` and `eval drift` read: the replayed recording (which must have ground truth)
// and its events file. Errors name the file.
struct Replay {
  drivers::recording::Recording recording;
  EventLog events;
};
platform::Result<Replay> open_replay(const std::string& events_path, const std::string& recording_path);

struct LoopEvalOptions {
  // What a correct loop closure is (both rules); truth.radius_m is --radius-m.
  ClosureTruthOptions truth;
  // Earlier keyframes closer in time than this are not loop closures (the same pass); they do not
  // count as true matches for recall. As `eval place`'s same-recording exclusion.
  double min_separation_s = 30.0;
};
std::string describe(const LoopEvalOptions& options);

enum class Outcome { kNoMatch, kSingleValid, kMultipleValid, kValidWithFalsePositives, kInvalid };
inline constexpr std::array<Outcome, 5> kAllOutcomes = {Outcome::kNoMatch, Outcome::kSingleValid,
                                                        Outcome::kMultipleValid,
                                                        Outcome::kValidWithFalsePositives, Outcome::kInvalid};
std::string_view to_string(Outcome outcome);
// The category of a query keyframe with `valid` and `invalid` candidates.
Outcome classify(int valid, int invalid);

// One candidate against ground truth.
struct ScoredCandidate {
  bool opposite = false;  // the direction it is scored as: the event's, or ground truth's if "unknown"
  bool valid = false;     // correct by the view-overlap rule in that direction (truth.view_overlap_ok)
  double distance_m = 0;  // ground-truth distance of the query and match cameras
  double heading_deg = 0; // ground-truth heading difference, [0, 180]
  ClosureTruth truth;     // the judgement of closure_truth.h: both rules, errors, direction label
};

// One query keyframe.
struct QueryResult {
  pipeline::KeyframeRef keyframe;
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // ground-truth camera centre
  // An earlier keyframe (>= min_separation_s before) overlaps it by the view-overlap rule in the
  // same direction / the opposite direction: a revisit, recall's denominator.
  bool true_same = false;
  bool true_opposite = false;
  Outcome before = Outcome::kNoMatch;  // over every candidate of this query
  Outcome after = Outcome::kNoMatch;   // over its accepted candidates
};

struct DirectionScore {
  int candidates = 0;        // candidates of this direction (before: all; after: accepted)
  int valid = 0;             // of them valid
  int queries_with_truth = 0;// recall's denominator: queries with a true match of this direction
  int queries_found = 0;     // of them, queries with a valid candidate of this direction
  double precision = 0;      // valid / candidates (0 without candidates)
  double recall = 0;         // queries_found / queries_with_truth (0 without such queries)
};

struct StageScore {
  std::string stage;  // "before" (all candidates) or "after" (accepted)
  DirectionScore same, opposite, all;
  std::array<int, 5> outcomes{};  // query keyframes per Outcome, kAllOutcomes order
};

// Accepted closures of one direction (by label; by ground truth when unknown) at both levels.
struct AcceptedLevel {
  int accepted = 0;
  int overlap_correct = 0;     // correct by the view-overlap rule (as StageScore after's valid)
  int pose_correct = 0;        // correct by the pose rule
  int with_pose = 0;           // carrying a relative_pose
  int labelled = 0;            // labelled same or opposite (not unknown)
  int label_ok = 0;            // ... and ground truth agrees
  int queries_with_truth = 0;  // recall's denominator, as DirectionScore's
  int queries_found_overlap = 0;
  int queries_found_pose = 0;  // queries with an accepted pose-correct closure of this direction
  double overlap_precision = 0, overlap_recall = 0, pose_precision = 0, pose_recall = 0;
  // Pose errors of the accepted closures correct by the view-overlap rule that carry a pose: how
  // far the published poses are from ground truth where the place itself was right.
  int error_samples = 0;
  double median_translation_error_m = 0;  // 0 without samples
  double median_rotation_error_deg = 0;
};

struct LoopEvaluation {
  std::vector<ScoredCandidate> candidates;  // parallel to EventLog::loop_closures
  std::vector<QueryResult> queries;         // in time order
  StageScore before, after;
  AcceptedLevel accepted_same, accepted_opposite, accepted_all;
  // Chance level: the share of earlier views (>= min_separation_s before) that overlap a query's
  // views by the view-overlap rule, same and opposite, averaged over the query keyframes that have
  // earlier views: what an earlier view drawn at random scores.
  double chance_same = 0, chance_opposite = 0;
};

// Query keyframes: the log's keyframe events if any (every keyframe was searched), else the
// distinct query keyframes of its loop closures. Keyframes are told apart by (session, t_ns). The
// ground truth is T_world_cam over time; every keyframe and match time must lie inside its span.
// `hfov_rad`: the ground-truth camera's horizontal field of view (groundtruth_hfov()), for the
// view-overlap rule's backward window. `T_gt_cam`: a rig's cameras in the ground-truth camera's
// frame (cameras_in_groundtruth_frame); each view's pose is ground truth composed with its camera's.
// Empty: every view is the ground-truth camera's (one-camera logs).
platform::Result<LoopEvaluation> evaluate_loops(const EventLog& log, const platform::Trajectory& truth,
                                                double hfov_rad, const LoopEvalOptions& options,
                                                std::span<const platform::Pose> T_gt_cam = {});

}  // namespace retrace::tools::eval
