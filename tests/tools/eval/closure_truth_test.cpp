// The one definition of a correct loop closure (tools/eval/closure_truth.h) on poses with a known
// relative pose: the pose rule's tolerances (and the regressor's looser one, only for regressed
// poses), the view-overlap rule's same-place and backward-window cases, the direction by ground
// truth that the pipeline's label is checked against, and the event fields it reads.
#include "tools/eval/closure_truth.h"

#include <cmath>
#include <string>

#include <gtest/gtest.h>

#include "tools/eval/loop_eval.h"

namespace retrace::tools::eval {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kHfov = 90 * kDeg;

// A level camera at (x, y, 1.5) whose optical axis points along world yaw (ccw from +x), y down.
platform::Pose camera(double x, double y, double yaw_deg) {
  const double yaw = yaw_deg * kDeg;
  Eigen::Matrix3d R;
  R.col(2) = Eigen::Vector3d(std::cos(yaw), std::sin(yaw), 0);
  R.col(1) = Eigen::Vector3d(0, 0, -1);
  R.col(0) = R.col(1).cross(R.col(2));
  platform::Pose p;
  p.t = Eigen::Vector3d(x, y, 1.5);
  p.q = Eigen::Quaterniond(R);
  return p;
}

pipeline::LoopClosureEvent closure(pipeline::Direction direction, std::optional<platform::Pose> relative_pose,
                                   std::string pose_source = "") {
  pipeline::LoopClosureEvent e;
  e.query = {10, 200, 0, 0};
  e.match = {2, 100, 0, 0};
  e.direction = direction;
  e.accepted = true;
  e.relative_pose = relative_pose;
  e.pose_source = std::move(pose_source);
  return e;
}

// `pose` moved by `dx` metres along its camera x axis and turned by `deg` about its camera y axis.
platform::Pose perturbed(const platform::Pose& pose, double dx, double deg) {
  platform::Pose p = pose;
  p.t += Eigen::Vector3d(dx, 0, 0);
  p.q = (pose.q * Eigen::Quaterniond(Eigen::AngleAxisd(deg * kDeg, Eigen::Vector3d::UnitY()))).normalized();
  return p;
}

const ClosureTruthOptions kRules;

TEST(ClosureTruth, RulesPrintTheirTolerances) {
  EXPECT_EQ(describe_pose_rule(kRules), "pose rule: 1.5 m / 10 deg (opposite regressed: 3 m / 10 deg)");
  EXPECT_EQ(
      describe_view_overlap_rule(kRules),
      "view-overlap rule: same direction within 5 m and heading within 30 deg; opposite: heading 180 +- 30 "
      "deg and within 5 m or in the query's field of view 2-11 m ahead");
}

TEST(ClosureTruth, SameDirectionPoseWithinToleranceIsCorrectAndTwoMetresOrFifteenDegreesOffIsNot) {
  // Query 2.2 m past the match on a slight bend: a known relative pose of 5 deg and ~2 m.
  const platform::Pose match = camera(8, 1, 0);
  const platform::Pose query = camera(10, 2, 5);
  const platform::Pose truth = match.inverse() * query;  // T_match_query
  ASSERT_GT(truth.t.norm(), 2.0);

  const ClosureTruth exact =
      judge_closure(closure(pipeline::Direction::kSame, truth, "pnp"), query, match, kHfov, kRules);
  EXPECT_TRUE(exact.has_truth);
  EXPECT_TRUE(exact.view_overlap_ok) << exact.view_overlap_reason;
  EXPECT_TRUE(exact.pose_ok);
  EXPECT_NEAR(exact.translation_error_m, 0.0, 1e-9);
  EXPECT_NEAR(exact.rotation_error_deg, 0.0, 1e-6);
  EXPECT_FALSE(exact.truth_opposite);
  EXPECT_TRUE(exact.direction_label_ok);
  EXPECT_NEAR(exact.distance_m, std::sqrt(5.0), 1e-9);
  EXPECT_NEAR(exact.heading_deg, 5.0, 1e-6);

  const auto judge = [&](const platform::Pose& published, const std::string& source = "pnp") {
    return judge_closure(closure(pipeline::Direction::kSame, published, source), query, match, kHfov, kRules);
  };
  const ClosureTruth near = judge(perturbed(truth, 1.4, 8));
  EXPECT_TRUE(near.pose_ok);
  EXPECT_NEAR(near.translation_error_m, 1.4, 1e-9);
  EXPECT_NEAR(near.rotation_error_deg, 8.0, 1e-6);
  const ClosureTruth two_metres = judge(perturbed(truth, 2.0, 0));
  EXPECT_FALSE(two_metres.pose_ok);
  EXPECT_NEAR(two_metres.translation_error_m, 2.0, 1e-9);
  EXPECT_TRUE(two_metres.view_overlap_ok);  // the place is right; only the pose is wrong
  const ClosureTruth fifteen_degrees = judge(perturbed(truth, 0, 15));
  EXPECT_FALSE(fifteen_degrees.pose_ok);
  EXPECT_NEAR(fifteen_degrees.rotation_error_deg, 15.0, 1e-6);

  // No relative pose: never correct by the pose rule, still the right place.
  const ClosureTruth no_pose =
      judge_closure(closure(pipeline::Direction::kSame, std::nullopt), query, match, kHfov, kRules);
  EXPECT_TRUE(no_pose.has_truth);
  EXPECT_FALSE(no_pose.has_pose);
  EXPECT_FALSE(no_pose.pose_ok);
  EXPECT_TRUE(no_pose.view_overlap_ok);
}

TEST(ClosureTruth, RegressorToleranceAppliesOnlyToRegressedPoses) {
  const platform::Pose match = camera(8, 1, 0);
  const platform::Pose query = camera(10, 2, 5);
  const platform::Pose truth = match.inverse() * query;
  const platform::Pose off = perturbed(truth, 2.5, 0);  // beyond 1.5 m, within 3 m
  for (const std::string source : {"pnp", "essential", ""}) {
    const ClosureTruth t =
        judge_closure(closure(pipeline::Direction::kSame, off, source), query, match, kHfov, kRules);
    EXPECT_FALSE(t.pose_ok) << "pose_source '" << source << "'";
    EXPECT_FALSE(t.regressor_tolerance);
  }
  const ClosureTruth regressed =
      judge_closure(closure(pipeline::Direction::kSame, off, "regressor"), query, match, kHfov, kRules);
  EXPECT_TRUE(regressed.regressor_tolerance);
  EXPECT_TRUE(regressed.pose_ok);
  EXPECT_FALSE(judge_closure(closure(pipeline::Direction::kSame, perturbed(truth, 3.5, 0), "regressor"),
                             query, match, kHfov, kRules)
                   .pose_ok);
  EXPECT_FALSE(judge_closure(closure(pipeline::Direction::kSame, perturbed(truth, 0, 15), "regressor"), query,
                             match, kHfov, kRules)
                   .pose_ok);  // the rotation tolerance stays 10 deg
  // A looser regressor tolerance in the options is honoured.
  ClosureTruthOptions loose;
  loose.opposite_translation_m = 4.0;
  EXPECT_TRUE(judge_closure(closure(pipeline::Direction::kSame, perturbed(truth, 3.5, 0), "regressor"), query,
                            match, kHfov, loose)
                  .pose_ok);
}

TEST(ClosureTruth, OppositeDirectionByWindowAndLabelCheck) {
  // Driving back along -x: the query at x = 50 looks at the match 8 m ahead, which faced +x.
  const platform::Pose query = camera(50, 0.5, 180);
  const platform::Pose match = camera(42, -0.5, 0);
  const platform::Pose truth = match.inverse() * query;
  EXPECT_NEAR(platform::rotation_angle(truth.q, Eigen::Quaterniond::Identity()), M_PI, 1e-9);

  const ClosureTruth right =
      judge_closure(closure(pipeline::Direction::kOpposite, truth, "regressor"), query, match, kHfov, kRules);
  EXPECT_TRUE(right.truth_opposite);
  EXPECT_TRUE(right.direction_labelled);
  EXPECT_TRUE(right.direction_label_ok);
  EXPECT_TRUE(right.view_overlap_ok)
      << right.view_overlap_reason;  // 8 m: in the 2-11 m window, not the 5 m radius
  EXPECT_TRUE(right.pose_ok);

  // Labelled "same": the label is wrong, and so is the candidate by the view-overlap rule; the pose
  // is judged on its own.
  const ClosureTruth wrong_label =
      judge_closure(closure(pipeline::Direction::kSame, truth, "pnp"), query, match, kHfov, kRules);
  EXPECT_TRUE(wrong_label.truth_opposite);
  EXPECT_FALSE(wrong_label.direction_label_ok);
  EXPECT_FALSE(wrong_label.view_overlap_ok);
  EXPECT_TRUE(wrong_label.pose_ok);
  // Unknown: no label to be right, either direction may overlap.
  const ClosureTruth unknown =
      judge_closure(closure(pipeline::Direction::kUnknown, std::nullopt), query, match, kHfov, kRules);
  EXPECT_FALSE(unknown.direction_labelled);
  EXPECT_FALSE(unknown.direction_label_ok);
  EXPECT_TRUE(unknown.view_overlap_ok);
  // ... unless the view_direction field gives one.
  EXPECT_TRUE(judge_closure(closure(pipeline::Direction::kUnknown, std::nullopt), query, match, kHfov, kRules,
                            pipeline::Direction::kOpposite)
                  .direction_label_ok);

  // The same match behind the query, or without a field of view (no window), does not overlap.
  EXPECT_FALSE(judge_closure(closure(pipeline::Direction::kOpposite, std::nullopt), query, camera(58, 0, 0),
                             kHfov, kRules)
                   .view_overlap_ok);
  EXPECT_FALSE(judge_closure(closure(pipeline::Direction::kOpposite, std::nullopt), query, match, 0.0, kRules)
                   .view_overlap_ok);
  // Within 5 m facing each other overlaps with or without the window.
  EXPECT_TRUE(judge_closure(closure(pipeline::Direction::kOpposite, std::nullopt), query, camera(53, 0, 0),
                            0.0, kRules)
                  .view_overlap_ok);

  // An older log's opposite pose (no pose_source) is taken as regressed; pnp is held to 1.5 m.
  const platform::Pose off = perturbed(truth, 2.5, 0);
  const ClosureTruth old_log =
      judge_closure(closure(pipeline::Direction::kOpposite, off), query, match, kHfov, kRules);
  EXPECT_TRUE(old_log.regressor_tolerance);
  EXPECT_TRUE(old_log.pose_ok);
  EXPECT_FALSE(judge_closure(closure(pipeline::Direction::kOpposite, off, "pnp"), query, match, kHfov, kRules)
                   .pose_ok);
}

TEST(ClosureTruth, DirectionByOpticalAxesAndViewOverlapByHeading) {
  const platform::Pose a = camera(0, 0, 0);
  EXPECT_FALSE(truth_opposite(a, camera(1, 0, 80)));
  EXPECT_TRUE(truth_opposite(a, camera(1, 0, 100)));
  EXPECT_TRUE(truth_opposite(a, camera(1, 0, 180)));
  EXPECT_EQ(view_overlap(a, camera(3, 0, 20), kHfov, kRules), ViewOverlap::kSame);
  EXPECT_EQ(view_overlap(a, camera(3, 0, 40), kHfov, kRules), ViewOverlap::kNone);  // side-on
  EXPECT_EQ(view_overlap(a, camera(6, 0, 0), kHfov, kRules), ViewOverlap::kNone);   // too far for same
  EXPECT_EQ(view_overlap(a, camera(-2, 1, 170), kHfov, kRules), ViewOverlap::kOpposite);
  EXPECT_EQ(view_overlap(a, camera(9, 1, 175), kHfov, kRules), ViewOverlap::kOpposite);  // window ahead
  EXPECT_EQ(view_overlap(a, camera(9, 12, 175), kHfov, kRules), ViewOverlap::kNone);     // out of view
  EXPECT_EQ(view_overlap(a, camera(14, 0, 180), kHfov, kRules), ViewOverlap::kNone);     // beyond 11 m
}

TEST(ClosureTruth, TrajectoryLookupAndGroundTruthCamera) {
  std::vector<platform::StampedPose> samples = {{0, camera(0, 0, 0)}, {1000, camera(10, 0, 0)}};
  auto trajectory = platform::Trajectory::from_samples(std::move(samples));
  ASSERT_TRUE(trajectory);
  pipeline::LoopClosureEvent e = closure(pipeline::Direction::kSame, std::nullopt);
  e.query.t_ns = 300;  // x = 3
  e.match.t_ns = 100;  // x = 1
  const ClosureTruth inside = judge_closure(e, *trajectory, kHfov, kRules);
  EXPECT_TRUE(inside.has_truth);
  EXPECT_NEAR(inside.distance_m, 2.0, 1e-9);
  e.query.t_ns = 2000;
  EXPECT_FALSE(judge_closure(e, *trajectory, kHfov, kRules).has_truth);

  drivers::recording::RecordingInfo info;
  drivers::recording::CameraCalibration left;
  left.name = "left";
  left.width = 640;
  left.fx = 320;  // 90 deg
  drivers::recording::CameraCalibration right = left;
  right.name = "right";
  right.fx = 640;  // 53.1 deg
  info.cameras = {left, right};
  auto hfov = groundtruth_hfov(info);
  ASSERT_TRUE(hfov) << hfov.message();
  EXPECT_NEAR(*hfov, 90 * kDeg, 1e-9);
  info.groundtruth_frame = "right";
  EXPECT_NEAR(*groundtruth_hfov(info), 2 * std::atan(0.5), 1e-9);
  info.groundtruth_frame = "centre";
  auto unknown = groundtruth_hfov(info);
  ASSERT_FALSE(unknown);
  EXPECT_NE(unknown.message().find("groundtruth.frame"), std::string::npos) << unknown.message();
}

TEST(ClosureTruth, EventLogReadsPoseSourceAndViewDirection) {
  const std::string head =
      R"({"type":"loop_closure","query":{"keyframe":1,"t_ns":5},"match":{"keyframe":0,"t_ns":1},"score":1,)";
  auto log = parse_event_log(
      head +
          R"("direction":"opposite","accepted":true,"relative_pose":{"t":[0,0,0],"q":[1,0,0,0]},)"
          R"("pose_source":"pnp","view_direction":"opposite","verification":{"method":"pnp","inliers":40}})"
          "\n" +
          head +
          R"("direction":"unknown","accepted":false,"relative_pose":null,"pose_source":"none",)"
          R"("view_direction":"same"})"
          "\n" +
          head + R"("direction":"opposite","accepted":true,"relative_pose":{"t":[0,0,0],"q":[1,0,0,0]}})",
      "v.jsonl");
  ASSERT_TRUE(log) << log.message();
  ASSERT_EQ(log->loop_closures.size(), 3U);
  ASSERT_EQ(log->view_directions.size(), 3U);
  EXPECT_EQ(log->loop_closures[0].pose_source, "pnp");
  EXPECT_EQ(effective_pose_source(log->loop_closures[0]), "pnp");
  EXPECT_EQ(log->view_directions[0], pipeline::Direction::kOpposite);
  EXPECT_EQ(log->loop_closures[1].pose_source, "");  // "none"
  EXPECT_EQ(log->view_directions[1], pipeline::Direction::kSame);
  EXPECT_EQ(direction_label(log->loop_closures[1], log->view_directions[1]), pipeline::Direction::kSame);
  EXPECT_EQ(log->loop_closures[2].pose_source, "");  // an older log
  EXPECT_EQ(effective_pose_source(log->loop_closures[2]), "regressor");
  EXPECT_EQ(log->view_directions[2], pipeline::Direction::kUnknown);

  auto bad_source =
      parse_event_log(head + R"("direction":"same","accepted":true,"pose_source":"magic"})", "v.jsonl");
  ASSERT_FALSE(bad_source);
  EXPECT_NE(bad_source.message().find("v.jsonl:1: field 'pose_source'"), std::string::npos)
      << bad_source.message();
  auto bad_view = parse_event_log(
      "\n" + head + R"("direction":"same","accepted":true,"view_direction":"left"})", "v.jsonl");
  ASSERT_FALSE(bad_view);
  EXPECT_NE(bad_view.message().find("v.jsonl:2: field 'view_direction'"), std::string::npos)
      << bad_view.message();
}

}  // namespace
}  // namespace retrace::tools::eval
