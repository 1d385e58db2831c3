// The metrics of `retrace eval pose|loop|drift` on small hand-made cases with answers worked out by
// hand (docs/evaluation.md): pose errors of known pairs, the loop-closure outcome categories and
// precision/recall by direction on scripted events, the ATE of known trajectory pairs, and a pose
// graph that must undo the drift of a synthetic loop given one correct loop closure.
#include <cmath>
#include <iostream>
#include <random>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "tests/support/test_support.h"
#include "tools/eval/drift/drift.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/loop_eval.h"
#include "tools/eval/pose_eval.h"
#include "tools/eval/report.h"

namespace retrace::tools::eval {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kHfov = 90 * kDeg;  // the synthetic camera's horizontal field of view

platform::Pose pose_t(double x, double y, double z) {
  platform::Pose p;
  p.t = Eigen::Vector3d(x, y, z);
  return p;
}

// --- pose errors ---------------------------------------------------------------------------------

TEST(PoseError, KnownTranslationAndRotation) {
  platform::Pose truth = pose_t(1, 2, 3);
  platform::Pose predicted = pose_t(2, 4, 5);  // off by (1, 2, 2): 3 m
  predicted.q = Eigen::Quaterniond(Eigen::AngleAxisd(30 * kDeg, Eigen::Vector3d(1, 1, 0).normalized()));
  const PoseError e = pose_error(predicted, truth);
  EXPECT_NEAR(e.translation_m, 3.0, 1e-12);
  EXPECT_NEAR(e.rotation_deg, 30.0, 1e-9);

  // The same rotation written as -q is the same rotation: 0 deg, not 360.
  platform::Pose flipped = truth;
  flipped.q = Eigen::Quaterniond(-truth.q.w(), -truth.q.x(), -truth.q.y(), -truth.q.z());
  EXPECT_NEAR(pose_error(flipped, truth).rotation_deg, 0.0, 1e-9);
  // Rotation errors are angles between, whatever the axes: 170 deg about z vs -20 deg about z = 170.
  platform::Pose a;
  a.q = Eigen::Quaterniond(Eigen::AngleAxisd(150 * kDeg, Eigen::Vector3d::UnitZ()));
  platform::Pose b;
  b.q = Eigen::Quaterniond(Eigen::AngleAxisd(-20 * kDeg, Eigen::Vector3d::UnitZ()));
  EXPECT_NEAR(pose_error(a, b).rotation_deg, 170.0, 1e-9);
}

TEST(PoseError, MeanMedianAndTableBySequenceAndDirection) {
  const MeanMedian odd = mean_median({5, 1, 3});
  EXPECT_DOUBLE_EQ(odd.mean, 3.0);
  EXPECT_DOUBLE_EQ(odd.median, 3.0);
  const MeanMedian even = mean_median({10, 1, 3, 2});
  EXPECT_DOUBLE_EQ(even.mean, 4.0);
  EXPECT_DOUBLE_EQ(even.median, 2.5);

  // Sequence 0: forward 1 m/1°, 3 m/5°; backward 10 m/20°. Sequence 1: backward 2 m/2°.
  const std::vector<PairError> errors = {
      {0, false, {1, 1}}, {0, true, {10, 20}}, {0, false, {3, 5}}, {1, true, {2, 2}}};
  const auto rows = pose_table(errors, 2);
  ASSERT_EQ(rows.size(), 9U);  // (2 sequences + Combined) x (forward, backward, all)
  EXPECT_EQ(rows[0].sequence, 0);
  EXPECT_EQ(rows[0].case_name, "forward");
  EXPECT_EQ(rows[0].stats.samples, 2U);
  EXPECT_DOUBLE_EQ(rows[0].stats.mean_translation_m, 2.0);
  EXPECT_DOUBLE_EQ(rows[0].stats.mean_rotation_deg, 3.0);
  EXPECT_EQ(rows[1].stats.samples, 1U);  // sequence 0 backward
  EXPECT_DOUBLE_EQ(rows[1].stats.median_translation_m, 10.0);
  EXPECT_EQ(rows[2].stats.samples, 3U);  // sequence 0 all
  EXPECT_DOUBLE_EQ(rows[2].stats.median_translation_m, 3.0);
  EXPECT_EQ(rows[3].stats.samples, 0U);  // sequence 1 forward: none
  EXPECT_EQ(rows[6].sequence, -1);       // Combined forward
  EXPECT_EQ(rows[7].stats.samples, 2U);  // Combined backward: 10 m and 2 m
  EXPECT_DOUBLE_EQ(rows[7].stats.mean_translation_m, 6.0);
  EXPECT_EQ(rows[8].stats.samples, 4U);
  EXPECT_DOUBLE_EQ(rows[8].stats.median_rotation_deg, 3.5);  // 1, 2, 5, 20
}

// --- loop closures -------------------------------------------------------------------------------

// Camera looking along +x (heading_positive) or -x on the ground plane (optical axis z -> world x).
Eigen::Quaterniond facing(bool heading_positive) {
  Eigen::Matrix3d R;  // columns: camera x (right), y (down), z (forward) in world coordinates
  if (heading_positive) {
    R << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  } else {
    R << 0, 0, -1, 1, 0, 0, 0, -1, 0;
  }
  return Eigen::Quaterniond(R);
}

// Out along x (0..100 s, x = t), back (100..200 s, x = 200 - t), out again (200..300 s, x = t - 200),
// one metre a second; a pose every second.
platform::Trajectory out_back_out() {
  std::vector<platform::StampedPose> samples;
  for (int t = 0; t <= 300; ++t) {
    const bool back = t > 100 && t <= 200;
    const double x = t <= 100 ? t : (back ? 200 - t : t - 200);
    platform::Pose p = pose_t(x, 0, 1.5);
    p.q = facing(!back);
    samples.push_back({static_cast<platform::TimeNs>(t) * platform::kNsPerSecond, p});
  }
  return *platform::Trajectory::from_samples(std::move(samples));
}

std::string keyframe_line(int t_s) {
  return fmt::format(R"({{"type":"keyframe","keyframe":{},"t_ns":{},"s_m":{},"session":0,"camera":0}})", t_s / 10,
                     static_cast<std::int64_t>(t_s) * platform::kNsPerSecond, t_s);
}

std::string loop_line(int query_s, int match_s, const char* direction, bool accepted) {
  return fmt::format(
      R"({{"type":"loop_closure","query":{{"keyframe":{},"t_ns":{},"s_m":0}},"match":{{"keyframe":{},"t_ns":{},)"
      R"("s_m":0,"session":0}},"score":0.8,"direction":"{}","accepted":{},"reason":"scripted",)"
      R"("relative_pose":{},"latency_ms":{{"total":1.0}}}})",
      query_s / 10, static_cast<std::int64_t>(query_s) * platform::kNsPerSecond, match_s / 10,
      static_cast<std::int64_t>(match_s) * platform::kNsPerSecond, direction, accepted,
      accepted ? R"({"t":[0,0,0],"q":[1,0,0,0]})" : "null");
}

TEST(LoopEval, ClassifiesEveryCategory) {
  EXPECT_EQ(classify(0, 0), Outcome::kNoMatch);
  EXPECT_EQ(classify(1, 0), Outcome::kSingleValid);
  EXPECT_EQ(classify(3, 0), Outcome::kMultipleValid);
  EXPECT_EQ(classify(1, 2), Outcome::kValidWithFalsePositives);
  EXPECT_EQ(classify(0, 1), Outcome::kInvalid);
}

TEST(LoopEval, ScriptedEventsOnAnOutBackOutRun) {
  std::string text = R"({"type":"stats","t_ns":0,"frames":1})" "\n\n";  // other types and blank lines skipped
  for (int t = 0; t <= 300; t += 10) text += keyframe_line(t) + "\n";
  text += loop_line(150, 50, "opposite", true) + "\n";    // x 50 vs 50, facing away: valid
  text += loop_line(150, 60, "opposite", false) + "\n";   // 10 m off: invalid
  text += loop_line(250, 50, "same", true) + "\n";        // x 50, both +x: valid
  text += loop_line(250, 150, "opposite", true) + "\n";   // x 50, facing away: valid
  text += loop_line(180, 60, "opposite", true) + "\n";    // x 20 vs 60: invalid
  text += loop_line(230, 30, "opposite", false) + "\n";   // same place but facing the same way: invalid
  text += loop_line(270, 70, "unknown", true) + "\n";     // scored by ground truth as same: valid
  text += loop_line(200, 0, "opposite", false) + "\n";    // valid, but rejected
  auto log = parse_event_log(text, "scripted.jsonl");
  ASSERT_TRUE(log) << log.message();
  EXPECT_EQ(log->keyframes.size(), 31U);
  ASSERT_EQ(log->loop_closures.size(), 8U);
  EXPECT_EQ(log->loop_closure_lines[0], 34);  // stats, blank, 31 keyframes, then the first

  auto result = evaluate_loops(*log, out_back_out(), kHfov, LoopEvalOptions{});
  ASSERT_TRUE(result) << result.message();
  const std::vector<bool> valid = {true, false, true, true, false, false, true, true};
  for (std::size_t i = 0; i < valid.size(); ++i) EXPECT_EQ(result->candidates[i].valid, valid[i]) << "event " << i;
  EXPECT_FALSE(result->candidates[6].opposite);  // "unknown" scored as ground truth says: same
  EXPECT_NEAR(result->candidates[4].distance_m, 40.0, 1e-9);
  EXPECT_NEAR(result->candidates[0].heading_deg, 180.0, 1e-6);

  // Outcomes, kAllOutcomes order: no match, single valid, multiple valid, valid + FP, invalid.
  EXPECT_EQ(result->before.outcomes, (std::array<int, 5>{25, 2, 1, 1, 2}));
  EXPECT_EQ(result->after.outcomes, (std::array<int, 5>{27, 2, 1, 0, 1}));
  ASSERT_EQ(result->queries.size(), 31U);
  EXPECT_EQ(result->queries[15].before, Outcome::kValidWithFalsePositives);  // t = 150 s
  EXPECT_EQ(result->queries[15].after, Outcome::kSingleValid);

  // Recall's denominators, by hand (the view-overlap rule, keyframes 10 m apart): opposite truth at
  // 110..200 s (back over the first pass: at the same x, or 110 s seeing the 80 s keyframe 10 m
  // ahead in view) and 210..290 s (out again over the way back >= 30 s earlier: at the same x from
  // 220 s, the keyframe 10 m ahead from 210 s); same truth at 210..300 s.
  const auto& b = result->before;
  EXPECT_EQ(b.same.queries_with_truth, 10);
  EXPECT_EQ(b.opposite.queries_with_truth, 19);
  EXPECT_EQ(b.all.queries_with_truth, 20);
  EXPECT_EQ(b.same.candidates, 2);
  EXPECT_DOUBLE_EQ(b.same.precision, 1.0);
  EXPECT_DOUBLE_EQ(b.opposite.precision, 3.0 / 6.0);
  EXPECT_DOUBLE_EQ(b.all.precision, 5.0 / 8.0);
  EXPECT_DOUBLE_EQ(b.same.recall, 2.0 / 10.0);
  EXPECT_DOUBLE_EQ(b.opposite.recall, 3.0 / 19.0);
  EXPECT_DOUBLE_EQ(b.all.recall, 4.0 / 20.0);
  const auto& a = result->after;
  EXPECT_DOUBLE_EQ(a.same.precision, 1.0);
  EXPECT_DOUBLE_EQ(a.opposite.precision, 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(a.all.precision, 4.0 / 5.0);
  EXPECT_DOUBLE_EQ(a.opposite.recall, 2.0 / 19.0);
  EXPECT_DOUBLE_EQ(a.all.recall, 3.0 / 20.0);

  // Accepted closures at both levels. Every accepted event carries the identity pose: right for the
  // same-direction ones (same place, same way), 180 deg off for the opposite ones.
  const AcceptedLevel& same = result->accepted_same;  // events 2 and 6 (unknown, scored same)
  EXPECT_EQ(same.accepted, 2);
  EXPECT_EQ(same.overlap_correct, 2);
  EXPECT_EQ(same.pose_correct, 2);
  EXPECT_EQ(same.labelled, 1);  // event 6 has no label to check
  EXPECT_EQ(same.label_ok, 1);
  EXPECT_DOUBLE_EQ(same.pose_recall, 2.0 / 10.0);
  EXPECT_EQ(same.error_samples, 2);
  EXPECT_NEAR(same.median_rotation_error_deg, 0.0, 1e-6);
  const AcceptedLevel& opposite = result->accepted_opposite;  // events 0, 3 and 4
  EXPECT_EQ(opposite.accepted, 3);
  EXPECT_EQ(opposite.overlap_correct, 2);
  EXPECT_DOUBLE_EQ(opposite.overlap_precision, 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(opposite.overlap_recall, a.opposite.recall);
  EXPECT_EQ(opposite.pose_correct, 0);
  EXPECT_DOUBLE_EQ(opposite.pose_precision, 0.0);
  EXPECT_DOUBLE_EQ(opposite.pose_recall, 0.0);
  EXPECT_EQ(opposite.labelled, 3);
  EXPECT_EQ(opposite.label_ok, 3);       // event 4 is the wrong place but truly faces the other way
  EXPECT_EQ(opposite.error_samples, 2);  // the overlap-correct ones, 0 and 3
  EXPECT_NEAR(opposite.median_rotation_error_deg, 180.0, 1e-6);
  EXPECT_NEAR(opposite.median_translation_error_m, 0.0, 1e-9);
  EXPECT_TRUE(result->candidates[0].truth.regressor_tolerance);  // an old log's opposite pose: regressed
  EXPECT_FALSE(result->candidates[2].truth.regressor_tolerance);
  const AcceptedLevel& all = result->accepted_all;
  EXPECT_EQ(all.accepted, 5);
  EXPECT_EQ(all.pose_correct, 2);
  EXPECT_EQ(all.queries_with_truth, 20);
  EXPECT_DOUBLE_EQ(all.pose_recall, 2.0 / 20.0);
  EXPECT_EQ(all.label_ok, 4);

  // A larger radius makes the 10 m candidate valid.
  LoopEvalOptions wide;
  wide.truth.radius_m = 11;
  auto wider = evaluate_loops(*log, out_back_out(), kHfov, wide);
  ASSERT_TRUE(wider) << wider.message();
  EXPECT_TRUE(wider->candidates[1].valid);
  // Without a field of view the backward window is closed: 110 s and 210 s have no revisit.
  auto no_window = evaluate_loops(*log, out_back_out(), 0.0, LoopEvalOptions{});
  ASSERT_TRUE(no_window) << no_window.message();
  EXPECT_EQ(no_window->before.opposite.queries_with_truth, 17);
}

TEST(LoopEval, WithoutKeyframeEventsTheQueriesAreTheCandidatesQueries) {
  auto log = parse_event_log(loop_line(150, 50, "opposite", true) + "\n" + loop_line(150, 60, "opposite", true) +
                                 "\n" + loop_line(250, 50, "same", false),
                             "x.jsonl");
  ASSERT_TRUE(log) << log.message();
  auto result = evaluate_loops(*log, out_back_out(), kHfov, LoopEvalOptions{});
  ASSERT_TRUE(result) << result.message();
  ASSERT_EQ(result->queries.size(), 2U);  // 150 s and 250 s
  EXPECT_EQ(result->before.outcomes, (std::array<int, 5>{0, 1, 0, 1, 0}));
  EXPECT_EQ(result->after.outcomes, (std::array<int, 5>{1, 0, 0, 1, 0}));
}

TEST(LoopEval, ErrorsNameTheLineAndField) {
  auto bad = parse_event_log(keyframe_line(0) + "\n{\"type\":\"loop_closure\",\"query\":{\"keyframe\":1}}\n", "e.jsonl");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.message().find("e.jsonl:2: field 'query.t_ns'"), std::string::npos) << bad.message();
  auto direction = parse_event_log(
      R"({"type":"loop_closure","query":{"keyframe":1,"t_ns":5},"match":{"keyframe":0,"t_ns":1},"score":1,"direction":"sideways","accepted":true})",
      "e.jsonl");
  ASSERT_FALSE(direction);
  EXPECT_NE(direction.message().find("e.jsonl:1: field 'direction'"), std::string::npos) << direction.message();
  auto json = parse_event_log("{not json", "e.jsonl");
  ASSERT_FALSE(json);
  EXPECT_NE(json.message().find("e.jsonl:1: not a JSON object"), std::string::npos) << json.message();
  // A keyframe outside the ground truth is named.
  auto late = parse_event_log(keyframe_line(400), "e.jsonl");
  ASSERT_TRUE(late);
  auto result = evaluate_loops(*late, out_back_out(), kHfov, LoopEvalOptions{});
  ASSERT_FALSE(result);
  EXPECT_NE(result.message().find("keyframe 40"), std::string::npos) << result.message();
}

// --- ATE -----------------------------------------------------------------------------------------

TEST(Ate, ARotatedAndTranslatedCopyHasZeroError) {
  auto rng = testing::seeded_rng(11);
  std::normal_distribution<double> n(0, 10);
  std::vector<Eigen::Vector3d> truth;
  for (int i = 0; i < 50; ++i) truth.emplace_back(n(rng), n(rng), n(rng));
  const Eigen::Matrix3d R3 = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, -2, 0.5).normalized()).toRotationMatrix();
  const Eigen::Matrix3d Rz = Eigen::AngleAxisd(-2.1, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  std::vector<Eigen::Vector3d> moved3;
  std::vector<Eigen::Vector3d> moved2;
  for (const auto& p : truth) {
    moved3.push_back(R3 * p + Eigen::Vector3d(100, -40, 7));
    moved2.push_back(Rz * p + Eigen::Vector3d(-3, 12, 0));
  }
  auto se3 = drift::absolute_trajectory_error(moved3, truth, /*planar=*/false);
  ASSERT_TRUE(se3) << se3.message();
  EXPECT_LT(se3->rmse_m, 1e-9);
  auto se2 = drift::absolute_trajectory_error(moved2, truth, /*planar=*/true);
  ASSERT_TRUE(se2) << se2.message();
  EXPECT_LT(se2->rmse_m, 1e-9);
  // A 3-D rotation is not an SE(2) motion: planar alignment cannot undo it.
  auto wrong = drift::absolute_trajectory_error(moved3, truth, /*planar=*/true);
  ASSERT_TRUE(wrong);
  EXPECT_GT(wrong->rmse_m, 1.0);
}

TEST(Ate, KnownResidualsGiveTheKnownRmse) {
  // A 2 m segment estimated as 4 m: centred on each other, each end is 1 m off.
  auto segment = drift::absolute_trajectory_error({{0, 0, 0}, {4, 0, 0}}, {{0, 0, 0}, {2, 0, 0}}, true);
  ASSERT_TRUE(segment) << segment.message();
  EXPECT_NEAR(segment->rmse_m, 1.0, 1e-12);
  EXPECT_NEAR(segment->max_m, 1.0, 1e-12);
  // A unit square (corners at distance sqrt 2 from its centre) estimated twice as large and moved:
  // the best rigid fit leaves every corner sqrt(2) off.
  const std::vector<Eigen::Vector3d> square = {{1, 1, 0}, {-1, 1, 0}, {-1, -1, 0}, {1, -1, 0}};
  std::vector<Eigen::Vector3d> doubled;
  for (const auto& p : square) doubled.push_back(2 * p + Eigen::Vector3d(5, 5, 5));
  auto sq = drift::absolute_trajectory_error(doubled, square, false);
  ASSERT_TRUE(sq) << sq.message();
  EXPECT_NEAR(sq->rmse_m, std::sqrt(2.0), 1e-9);
  EXPECT_NEAR(sq->mean_m, std::sqrt(2.0), 1e-9);

  EXPECT_FALSE(drift::absolute_trajectory_error({{0, 0, 0}}, {{0, 0, 0}}, true));
  EXPECT_FALSE(drift::absolute_trajectory_error({{0, 0, 0}, {1, 0, 0}}, {{0, 0, 0}}, true));
}

// --- planar poses and the pose graph -------------------------------------------------------------

TEST(Drift, ComposeAndBetweenAreInverse) {
  const drift::Pose2 a{3, -1, 2.5};
  const drift::Pose2 b{-4, 7, -2.9};
  const drift::Pose2 back = drift::compose(a, drift::between(a, b));
  EXPECT_NEAR(back.x, b.x, 1e-12);
  EXPECT_NEAR(back.y, b.y, 1e-12);
  EXPECT_NEAR(back.yaw, b.yaw, 1e-12);
  EXPECT_NEAR(drift::wrap_angle(3 * M_PI), M_PI, 1e-12);

  // A camera looking forward on the vehicle (x right, y down, z forward): a query camera 2 m ahead
  // and turned 90 deg left of the match camera is the vehicle 2 m ahead, yaw +90 deg.
  platform::Pose T_vehicle_cam = pose_t(1.0, 0.2, 1.5);
  Eigen::Matrix3d R;
  R << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  T_vehicle_cam.q = Eigen::Quaterniond(R);
  const drift::Pose2 vehicle_motion{2, 0, M_PI / 2};
  // T_match_query = T_cam_vehicle * T_vm_vq * T_vehicle_cam
  platform::Pose T_vm_vq = pose_t(2, 0, 0);
  T_vm_vq.q = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()));
  const platform::Pose T_match_query = T_vehicle_cam.inverse() * T_vm_vq * T_vehicle_cam;
  const drift::Pose2 got = drift::vehicle_relative_pose(T_match_query, T_vehicle_cam);
  EXPECT_NEAR(got.x, vehicle_motion.x, 1e-9);
  EXPECT_NEAR(got.y, vehicle_motion.y, 1e-9);
  EXPECT_NEAR(got.yaw, vehicle_motion.yaw, 1e-9);
}

TEST(Drift, OneCorrectLoopClosureUndoesTheDriftOfALoop) {
  if (!drift::pose_graph_available()) GTEST_SKIP() << "built without Ceres";
  // A 40-step circle of radius 20 m back to its start; the odometry overestimates every turn by
  // 0.01 rad (a yaw-rate bias) and every step by 2%.
  const int steps = 40;
  std::vector<drift::Pose2> truth;
  for (int i = 0; i <= steps; ++i) {
    const double a = 2 * M_PI * i / steps;
    truth.push_back({20 * std::sin(a), 20 - 20 * std::cos(a), drift::wrap_angle(a)});
  }
  std::vector<drift::Pose2> odometry = {truth[0]};
  for (int i = 0; i < steps; ++i) {
    drift::Pose2 step = drift::between(truth[i], truth[i + 1]);
    step.x *= 1.02;
    step.y *= 1.02;
    step.yaw += 0.01;
    odometry.push_back(drift::compose(odometry.back(), step));
  }
  auto positions = [](const std::vector<drift::Pose2>& p) {
    std::vector<Eigen::Vector3d> out;
    for (const auto& q : p) out.emplace_back(q.x, q.y, 0);
    return out;
  };
  auto before = drift::absolute_trajectory_error(positions(odometry), positions(truth), true);
  ASSERT_TRUE(before) << before.message();
  // The loop closure: the last pose seen from the first, as it truly is (the same place, a full turn).
  const std::vector<drift::LoopConstraint> loops = {
      {0, static_cast<std::size_t>(steps), drift::between(truth[0], truth[steps])}};
  // The graph's noise model must cover the odometry's errors (0.01 rad and 6 cm per 3.1 m step, about
  // 1 sigma here), else the robust loss rightly finds the loop closure inconsistent with the odometry
  // and drops it. The loop closure is exact: trusted more than a regressed one.
  drift::PoseGraphOptions options;
  options.odometry_sigma_per_m = 0.05;
  options.odometry_sigma_yaw_per_m = 0.01;
  options.loop_sigma_m = 0.1;
  options.loop_sigma_yaw_rad = 0.01;
  auto optimised = drift::optimise_pose_graph(odometry, loops, options);
  ASSERT_TRUE(optimised) << optimised.message();
  ASSERT_EQ(optimised->nodes.size(), odometry.size());
  auto after = drift::absolute_trajectory_error(positions(optimised->nodes), positions(truth), true);
  ASSERT_TRUE(after) << after.message();
  std::cout << "ATE odometry " << before->rmse_m << " m, with the loop closure " << after->rmse_m << " m ("
            << optimised->summary << ")\n";
  EXPECT_GT(before->rmse_m, 2.0);                   // the drift is real
  EXPECT_LT(after->rmse_m, 0.25 * before->rmse_m);  // and mostly gone
  // The loop is closed: the end is back near the start.
  EXPECT_LT(std::hypot(optimised->nodes.back().x - optimised->nodes.front().x,
                       optimised->nodes.back().y - optimised->nodes.front().y),
            0.5);

  // A wrong loop closure (the end 30 m away) is down-weighted by the robust loss: it must not
  // make things worse than odometry alone by much.
  std::vector<drift::LoopConstraint> with_outlier = loops;
  with_outlier.push_back({10, 30, {30, 0, 0}});
  auto robust = drift::optimise_pose_graph(odometry, with_outlier, options);
  ASSERT_TRUE(robust) << robust.message();
  auto robust_ate = drift::absolute_trajectory_error(positions(robust->nodes), positions(truth), true);
  ASSERT_TRUE(robust_ate);
  EXPECT_LT(robust_ate->rmse_m, before->rmse_m);

  EXPECT_FALSE(drift::optimise_pose_graph(odometry, {{0, 99, {}}}, drift::PoseGraphOptions{}));
}

TEST(Drift, RobustBackEndIgnoresOneFalseClosureThatBendsPlainLeastSquares) {
  if (!drift::pose_graph_available()) GTEST_SKIP() << "built without Ceres";
  // Out and back: 50 steps of 2 m along x, a U-turn of radius 3 m, 50 steps back along y = 6. The
  // odometry reads 2% long and turns 0.004 rad too far every step (a yaw-rate bias).
  std::vector<drift::Pose2> truth;
  for (int i = 0; i <= 50; ++i) truth.push_back({2.0 * i, 0, 0});
  for (int i = 1; i < 8; ++i) {
    const double a = -M_PI / 2 + M_PI * i / 8;
    truth.push_back({100 + 3 * std::cos(a), 3 + 3 * std::sin(a), drift::wrap_angle(a + M_PI / 2)});
  }
  const std::size_t back_start = truth.size();
  for (int i = 0; i <= 50; ++i) truth.push_back({100 - 2.0 * i, 6, M_PI});
  std::vector<drift::Pose2> odometry = {truth[0]};
  for (std::size_t i = 0; i + 1 < truth.size(); ++i) {
    drift::Pose2 step = drift::between(truth[i], truth[i + 1]);
    step.x *= 1.02;
    step.y *= 1.02;
    step.yaw += 0.004;
    odometry.push_back(drift::compose(odometry.back(), step));
  }
  auto positions = [](const std::vector<drift::Pose2>& p) {
    std::vector<Eigen::Vector3d> out;
    for (const auto& q : p) out.emplace_back(q.x, q.y, 0);
    return out;
  };
  auto ate = [&](const std::vector<drift::Pose2>& nodes) {
    auto a = drift::absolute_trajectory_error(positions(nodes), positions(truth), true);
    EXPECT_TRUE(a) << a.message();
    return a ? a->rmse_m : 1e9;
  };
  // Correct opposite-direction closures every 10 m of the way back, to the outbound node across the
  // road (6 m), with their true relative pose.
  std::vector<drift::LoopConstraint> correct;
  for (int i = 5; i <= 45; i += 5) {
    const std::size_t query = back_start + static_cast<std::size_t>(i);
    const std::size_t match = static_cast<std::size_t>(50 - i);
    correct.push_back({match, query, drift::between(truth[match], truth[query])});
  }
  // One false closure: near the end of the way back (x = 10) "recognised" as the outbound place at
  // x = 80, across the road as the true ones are. Perceptual aliasing, 70 m off.
  std::vector<drift::LoopConstraint> with_false = correct;
  with_false.push_back({40, back_start + 45, drift::between(truth[5], truth[back_start + 45])});

  drift::PoseGraphOptions options;
  options.odometry_sigma_per_m = 0.05;
  options.odometry_sigma_yaw_per_m = 0.01;
  options.loop_sigma_m = 0.3;
  options.loop_sigma_yaw_rad = 0.03;
  const double dead_reckoning = ate(odometry);
  auto good = drift::optimise_pose_graph(odometry, correct, options);
  ASSERT_TRUE(good) << good.message();
  EXPECT_TRUE(good->rejected.empty()) << "a correct closure was gated out";
  options.robust = false;
  auto plain = drift::optimise_pose_graph(odometry, with_false, options);
  ASSERT_TRUE(plain) << plain.message();
  EXPECT_TRUE(plain->rejected.empty());
  options.robust = true;
  auto robust = drift::optimise_pose_graph(odometry, with_false, options);
  ASSERT_TRUE(robust) << robust.message();
  const double good_ate = ate(good->nodes);
  const double plain_ate = ate(plain->nodes);
  const double robust_ate = ate(robust->nodes);
  std::cout << "ATE dead reckoning " << dead_reckoning << " m, correct closures " << good_ate
            << " m, with one false: plain " << plain_ate << " m, robust " << robust_ate << " m ("
            << robust->rejected.size() << " rejected, " << robust->solves << " solves)\n";
  EXPECT_GT(dead_reckoning, 2.0);             // the drift is real
  EXPECT_LT(good_ate, 0.3 * dead_reckoning);  // correct closures remove most of it
  EXPECT_GT(plain_ate, good_ate + 2.0);       // the false closure bends least squares
  EXPECT_NEAR(robust_ate, good_ate, 0.05 + 0.1 * good_ate);
  EXPECT_LT(robust_ate, 0.5 * plain_ate);
  ASSERT_EQ(robust->rejected.size(), 1U);
  EXPECT_EQ(robust->rejected[0], with_false.size() - 1);  // the false one, and only it
  ASSERT_EQ(robust->loop_chi2.size(), with_false.size());
  EXPECT_GT(robust->loop_chi2.back(), options.chi2_gate);
}

// --- report pieces -------------------------------------------------------------------------------

TEST(Report, EscapesAndTables) {
  EXPECT_EQ(html_escape("a<b & 'c'>\""), "a&lt;b &amp; &#39;c&#39;&gt;&quot;");
  const std::string table = csv_to_html_table("model,auc\nnet<1>,0.123456\n");
  EXPECT_NE(table.find("<th>model</th><th>auc</th>"), std::string::npos) << table;
  EXPECT_NE(table.find("<td>net&lt;1&gt;</td><td>0.123</td>"), std::string::npos) << table;
  EXPECT_EQ(shell_quote("plain/path-1.json"), "plain/path-1.json");
  EXPECT_EQ(shell_quote("it's here"), "'it'\\''s here'");
  EXPECT_EQ(command_line({"retrace", "eval", "a b"}), "retrace eval 'a b'");
}

}  // namespace
}  // namespace retrace::tools::eval
