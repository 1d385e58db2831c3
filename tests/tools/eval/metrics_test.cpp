// The metric maths of `retrace eval place` on hand-made cases whose answers are worked out in the
// comments, plus ground truth and retrieval on a few poses and 1-D descriptors.
#include "tools/eval/metrics.h"

#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "tools/eval/place_eval.h"

namespace retrace::tools::eval {
namespace {

constexpr double kEps = 1e-12;

TEST(EvalMetrics, PerfectRankingHasAucOneAndFullRecallAtFullPrecision) {
  // Every query with a positive is matched correctly and scores above the two negatives.
  const std::vector<TopMatch> q = {
      {0.9, true, true}, {0.8, true, true}, {0.7, true, true}, {0.2, false, false}, {0.1, false, false}};
  const auto curve = pr_curve(q);
  ASSERT_EQ(curve.size(), 5U);
  EXPECT_NEAR(pr_auc(curve), 1.0, kEps);
  EXPECT_NEAR(recall_at_full_precision(curve), 1.0, kEps);
  EXPECT_NEAR(curve.back().recall, 1.0, kEps);
  EXPECT_NEAR(curve.back().precision, 3.0 / 5.0, kEps);
}

TEST(EvalMetrics, HandComputedFourQueryCase) {
  // Scores 0.9 correct, 0.8 wrong, 0.7 correct (all three have positives), 0.6 a query without any.
  //   accept 1: TP 1 of 1 accepted, 3 with positives -> P 1,   R 1/3
  //   accept 2: TP 1 of 2                             -> P 1/2, R 1/3
  //   accept 3: TP 2 of 3                             -> P 2/3, R 2/3
  //   accept 4: TP 2 of 4                             -> P 1/2, R 2/3
  // AUC from (0, 1): 1/3 * 1 + 0 + 1/3 * (1/2 + 2/3) / 2 + 0 = 12/36 + 7/36 = 19/36.
  const std::vector<TopMatch> q = {
      {0.8, false, true}, {0.6, false, false}, {0.9, true, true}, {0.7, true, true}};
  const auto curve = pr_curve(q);
  ASSERT_EQ(curve.size(), 4U);
  const double expected[4][3] = {
      {0.9, 1.0, 1.0 / 3}, {0.8, 0.5, 1.0 / 3}, {0.7, 2.0 / 3, 2.0 / 3}, {0.6, 0.5, 2.0 / 3}};
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(curve[i].threshold, expected[i][0], kEps) << i;
    EXPECT_NEAR(curve[i].precision, expected[i][1], kEps) << i;
    EXPECT_NEAR(curve[i].recall, expected[i][2], kEps) << i;
  }
  EXPECT_NEAR(pr_auc(curve), 19.0 / 36.0, kEps);
  EXPECT_NEAR(recall_at_full_precision(curve), 1.0 / 3.0, kEps);
}

TEST(EvalMetrics, TiedScoresAreAcceptedTogether) {
  // A wrong and a right match at the same score: one point, P 1/2, never a 100%-precision step.
  const std::vector<TopMatch> q = {{0.5, false, true}, {0.5, true, true}};
  const auto curve = pr_curve(q);
  ASSERT_EQ(curve.size(), 1U);
  EXPECT_NEAR(curve[0].precision, 0.5, kEps);
  EXPECT_NEAR(curve[0].recall, 0.5, kEps);
  EXPECT_NEAR(recall_at_full_precision(curve), 0.0, kEps);
  EXPECT_NEAR(pr_auc(curve), 0.25, kEps);  // flat at 1/2 from recall 0 to 1/2
}

TEST(EvalMetrics, NoPositivesGivesAnEmptyCurve) {
  const std::vector<TopMatch> q = {{0.5, false, false}};
  EXPECT_TRUE(pr_curve(q).empty());
  EXPECT_EQ(pr_auc({}), 0.0);
  EXPECT_EQ(recall_at_full_precision({}), 0.0);
}

TEST(EvalMetrics, RecallAtK) {
  const std::vector<int> ranks = {0, 3, -1, 9, 10};
  EXPECT_NEAR(recall_at_k(ranks, 1), 1.0 / 5, kEps);
  EXPECT_NEAR(recall_at_k(ranks, 5), 2.0 / 5, kEps);
  EXPECT_NEAR(recall_at_k(ranks, 10), 3.0 / 5, kEps);
  EXPECT_NEAR(recall_at_k(ranks, 11), 4.0 / 5, kEps);
  EXPECT_EQ(recall_at_k({}, 1), 0.0);
}

platform::Pose pose(double x, double y, double yaw_deg) {
  // Camera z (optical axis) along world (cos yaw, sin yaw, 0), camera y down (world -z).
  const double yaw = yaw_deg * M_PI / 180.0;
  Eigen::Matrix3d R;
  R.col(2) = Eigen::Vector3d(std::cos(yaw), std::sin(yaw), 0);
  R.col(1) = Eigen::Vector3d(0, 0, -1);
  R.col(0) = R.col(1).cross(R.col(2));
  platform::Pose p;
  p.t = Eigen::Vector3d(x, y, 0);
  p.q = Eigen::Quaterniond(R);
  return p;
}

TEST(EvalPlace, GroundTruthClassifiesByDistanceHeadingAndTime) {
  const platform::TimeNs s = 1'000'000'000;
  const std::vector<EvalSample> queries = {{0, 100 * s, pose(0, 0, 0)}};
  const std::vector<EvalSample> db = {
      {1, 0, pose(3, 0, 10)},      // 3 m, 10 deg: forward
      {2, 0, pose(-2, 2, 175)},    // 2.8 m, 175 deg: backward
      {3, 0, pose(1, 0, 60)},      // close but side-on (60 deg): not a positive at tol 30
      {4, 0, pose(6, 0, 0)},       // 6 m: too far
      {5, 80 * s, pose(0, 1, 0)},  // 20 s from the query: excluded in the same recording
  };
  PlaceEvalOptions options;
  auto rel = ground_truth(queries, db, /*same_recording=*/true, options);
  EXPECT_EQ(rel[0], (std::vector<Relation>{Relation::kForward, Relation::kBackward, Relation::kNegative,
                                           Relation::kNegative, Relation::kExcluded}));
  rel = ground_truth(queries, db, /*same_recording=*/false, options);
  EXPECT_EQ(rel[0][4], Relation::kForward);
  options.heading_tol_deg = 90;  // pure distance: side-on counts, split at 90 deg
  rel = ground_truth(queries, db, false, options);
  EXPECT_EQ(rel[0][2], Relation::kForward);
}

TEST(EvalPlace, GroundTruthBackwardWindowNeedsTheFieldOfView) {
  // The view-overlap rule (closure_truth.h): a frame 8 m ahead facing back is a backward positive
  // when the query's field of view is known (mining's 2-11 m window), not by the 5 m radius alone.
  const std::vector<EvalSample> queries = {{0, 0, pose(0, 0, 0)}};
  const std::vector<EvalSample> db = {
      {1, 0, pose(8, 1, 180)},   // 8 m ahead, in view, facing back
      {2, 0, pose(-8, 0, 180)},  // 8 m behind
      {3, 0, pose(8, 1, 0)},     // 8 m ahead, same way: too far for a forward positive
  };
  PlaceEvalOptions options;
  EXPECT_EQ(ground_truth(queries, db, false, options)[0],
            (std::vector<Relation>{Relation::kNegative, Relation::kNegative, Relation::kNegative}));
  options.hfov_rad = M_PI / 2;
  EXPECT_EQ(ground_truth(queries, db, false, options)[0],
            (std::vector<Relation>{Relation::kBackward, Relation::kNegative, Relation::kNegative}));
}

TEST(EvalPlace, EvaluateRanksByDescriptorDistancePerCase) {
  using R = Relation;
  // 1-D descriptors. Query 0: forward positive db1 ranked 2nd, backward db2 ranked 1st.
  // Query 1: no positives (a negative). Query 2: every db sample excluded (left out).
  const std::vector<std::vector<float>> qd = {{0.0F}, {5.0F}, {0.0F}};
  const std::vector<std::vector<float>> dd = {{0.1F}, {0.5F}, {0.05F}};
  const std::vector<std::vector<Relation>> rel = {{R::kNegative, R::kForward, R::kBackward},
                                                  {R::kNegative, R::kNegative, R::kNegative},
                                                  {R::kExcluded, R::kExcluded, R::kExcluded}};
  const auto m = evaluate(qd, dd, rel);
  ASSERT_EQ(m.size(), 3U);
  EXPECT_EQ(m[0].kind, EvalCase::kForward);
  EXPECT_EQ(m[0].queries, 1);
  EXPECT_EQ(m[0].negatives, 1);
  EXPECT_EQ(m[0].recall_at_1, 0.0);  // order db2, db0, db1: forward positive at rank 2
  EXPECT_EQ(m[0].recall_at_5, 1.0);
  EXPECT_EQ(m[1].recall_at_1, 1.0);  // backward positive first
  EXPECT_EQ(m[1].auc, 1.0);          // its score beats the negative's
  EXPECT_EQ(m[2].recall_at_1, 1.0);
  // Chance: query 0 has one forward and one backward positive among its three candidates.
  EXPECT_DOUBLE_EQ(m[0].chance_at_1, 1.0 / 3.0);
  EXPECT_DOUBLE_EQ(m[1].chance_at_1, 1.0 / 3.0);
  EXPECT_DOUBLE_EQ(m[2].chance_at_1, 2.0 / 3.0);  // "all": either kind
}

}  // namespace
}  // namespace retrace::tools::eval
