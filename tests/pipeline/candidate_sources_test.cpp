// The candidate sources on their own (pipeline/candidate_sources.h): dead reckoning integrates a
// drive into planar poses, the pose prior names the keyframes an out-and-back pass should see
// (opposite-facing ones ahead, same-facing ones beside) with an uncertainty that grows with travel
// and shrinks at an anchoring closure, and loop tracking predicts the receding keyframes after a
// verified opposite closure. Also the odometry consistency check that every verified pose passes.
#include "pipeline/candidate_sources.h"

#include <cmath>

#include <gtest/gtest.h>

#include "pipeline/verifiers.h"
#include "platform/planar_pose.h"
#include "tests/pipeline/rig_fixture.h"

namespace retrace::pipeline {
namespace {

constexpr double kDeg = M_PI / 180.0;

RigCameras rig() { return fixture::front_rig(); }

DatabaseRow row(std::uint64_t id, double s_m, platform::PlanarPose odometry, std::uint32_t session = 1) {
  DatabaseRow r;
  r.ref.keyframe = id;
  r.ref.s_m = s_m;
  r.ref.session = session;
  r.ref.odometry_yaw_rad = odometry.yaw_rad;
  r.odometry = odometry;
  return r;
}

// Out along x to x = 40 every 2 m (keyframes 0..20), a half turn, back along y = 1 facing -x.
std::vector<DatabaseRow> out_and_back(double back_to_x) {
  std::vector<DatabaseRow> rows;
  for (int k = 0; k <= 20; ++k) rows.push_back(row(k, 2.0 * k, {2.0 * k, 0, 0}));
  double s = 40.0 + M_PI * 0.5;  // the turn, radius 0.5 m
  std::uint64_t id = 21;
  for (double x = 40; x >= back_to_x; x -= 2.0, s += 2.0) rows.push_back(row(id++, s, {x, 1.0, M_PI}));
  return rows;
}

TEST(PlanarPose, ComposesAndInvertsLikeThePoseItStandsFor) {
  const platform::PlanarPose a{1.0, -2.0, 30 * kDeg}, b{0.5, 3.0, -100 * kDeg};
  const platform::PlanarPose ab = a * b;
  const platform::Pose expected = a.to_pose() * b.to_pose();
  EXPECT_NEAR(ab.x, expected.t.x(), 1e-12);
  EXPECT_NEAR(ab.y, expected.t.y(), 1e-12);
  EXPECT_NEAR(ab.yaw_rad, platform::PlanarPose::from_pose(expected).yaw_rad, 1e-12);
  const platform::PlanarPose identity = a * a.inverse();
  EXPECT_NEAR(std::hypot(identity.x, identity.y), 0, 1e-12);
  EXPECT_NEAR(identity.yaw_rad, 0, 1e-12);
  EXPECT_NEAR(std::abs(platform::wrap_angle(3 * M_PI)), M_PI, 1e-12);
  EXPECT_NEAR(platform::wrap_angle(0.5 + 4 * M_PI), 0.5, 1e-12);
}

TEST(DeadReckoning, IntegratesADriveRoundAnArcToItsChords) {
  DeadReckoning dr;
  // 10 m straight, then a left arc of radius 10 m, keyframes 1 m apart.
  platform::PlanarPose last;
  for (int k = 0; k <= 10; ++k) last = dr.advance(k, 0.0);
  EXPECT_NEAR(last.x, 10.0, 1e-12);
  for (int k = 1; k <= 15; ++k) last = dr.advance(10.0 + k, k * 0.1);
  // On the circle centred at (10, 10): 1.5 rad round it.
  const double truth_x = 10 + 10 * std::sin(1.5), truth_y = 10 - 10 * std::cos(1.5);
  EXPECT_NEAR(last.x, truth_x, 0.02);
  EXPECT_NEAR(last.y, truth_y, 0.02);
  EXPECT_NEAR(last.yaw_rad, 1.5, 1e-12);
}

TEST(PosePrior, NamesTheOppositeFacingKeyframeAheadOfAQueryOnTheWayBack) {
  const std::vector<DatabaseRow> rows = out_and_back(20);
  const DatabaseRow& query = rows.back();  // x = 20, facing -x
  PosePriorOptions options;
  options.opposite_candidates = 2;
  const PosePrior prior(options);
  const auto opposite = prior.candidates(query, rows, rig(), true, 10.0);
  ASSERT_EQ(opposite.size(), 2u);
  // Best placed: the outbound keyframe opposite_ahead_m = 6 m ahead of the query (x = 14).
  EXPECT_EQ(rows[opposite[0].row].odometry->x, 14.0);
  // The query vehicle in that keyframe's frame: 6 m ahead of it, turned round, 1 m to its left.
  EXPECT_NEAR(opposite[0].T_match_query.x, 6.0, 1e-9);
  EXPECT_NEAR(opposite[0].T_match_query.y, 1.0, 1e-9);
  EXPECT_NEAR(std::abs(opposite[0].T_match_query.yaw_rad), M_PI, 1e-9);
  // Uncertainty: 2 m + 10 % of the travel between the two keyframes.
  const double travel = query.ref.s_m - rows[opposite[0].row].ref.s_m;
  EXPECT_NEAR(opposite[0].radius_m, 2.0 + 0.1 * travel, 1e-9);
  EXPECT_NEAR(opposite[0].yaw_tol_rad, (5.0 + 0.1 * travel) * kDeg, 1e-9);
  // The second is at least 4 m of travel from the first.
  EXPECT_GE(std::abs(rows[opposite[1].row].ref.s_m - rows[opposite[0].row].ref.s_m), 4.0);
  // No keyframe faces the query's way: no same-facing candidates outside the recent ones.
  EXPECT_TRUE(prior.candidates(query, rows, rig(), false, 10.0).empty());
}

TEST(PosePrior, SaysNothingWhereItsUncertaintyIsTooWideOrWithoutOdometry) {
  const std::vector<DatabaseRow> rows = out_and_back(0);
  PosePriorOptions options;
  options.max_radius_m = 4.0;  // 2 m + 10 % of at most 20 m of travel
  const PosePrior prior(options);
  // At x = 0 on the way back the outbound keyframes there are 80 m of travel away.
  EXPECT_TRUE(prior.candidates(rows.back(), rows, rig(), true, 10.0).empty());
  DatabaseRow blind = rows.back();
  blind.odometry.reset();
  EXPECT_TRUE(PosePrior(PosePriorOptions{}).candidates(blind, rows, rig(), true, 10.0).empty());
  PosePriorOptions off;
  off.enabled = false;
  EXPECT_TRUE(PosePrior(off).candidates(rows.back(), rows, rig(), true, 10.0).empty());
}

TEST(PosePrior, AnAnchoringClosureCorrectsDriftedDeadReckoningAndNarrowsTheWindow) {
  // Dead reckoning of the way back drifted 3 m sideways and 4 deg: the truth is out_and_back's.
  std::vector<DatabaseRow> rows = out_and_back(10);
  const platform::PlanarPose drift{0.0, 3.0, 4 * kDeg};
  std::vector<DatabaseRow> drifted = rows;
  for (std::size_t i = 21; i < drifted.size(); ++i) {
    drifted[i].odometry = drift * *rows[i].odometry;
    drifted[i].ref.odometry_yaw_rad = drifted[i].odometry->yaw_rad;
  }
  PosePrior prior(PosePriorOptions{});
  const DatabaseRow& query = drifted.back();  // truly at x = 10
  auto before = prior.candidates(query, drifted, rig(), true, 10.0);
  ASSERT_FALSE(before.empty());
  const platform::PlanarPose truth_before = rows[before[0].row].odometry->inverse() * *rows.back().odometry;
  EXPECT_GT(
      std::hypot(before[0].T_match_query.x - truth_before.x, before[0].T_match_query.y - truth_before.y),
      2.0);

  // A closure a few keyframes earlier measured the true pose of keyframe 30 (x = 22) in keyframe 8's frame.
  const std::size_t q = 30, m = 8;
  prior.anchor(drifted[q], drifted[m], (rows[m].odometry->inverse() * *rows[q].odometry).to_pose());
  auto after = prior.candidates(query, drifted, rig(), true, 10.0);
  ASSERT_FALSE(after.empty());
  const platform::PlanarPose truth_after = rows[after[0].row].odometry->inverse() * *rows.back().odometry;
  EXPECT_LT(std::hypot(after[0].T_match_query.x - truth_after.x, after[0].T_match_query.y - truth_after.y),
            0.05);
  EXPECT_NEAR(platform::wrap_angle(after[0].T_match_query.yaw_rad - truth_after.yaw_rad), 0, 1e-6);
  // The window: 2 m + 10 % of the travel since the anchor on both sides, not since the match.
  EXPECT_LT(after[0].radius_m, before[0].radius_m - 2.0);
}

TEST(PosePrior, AnotherSessionsKeyframesAreCandidatesOnlyOnceAClosureTiedTheTwoFrames) {
  // Session 1 (from the map) drove out along x, a keyframe every 2 m. Session 2 drives the same
  // road the same way, 1 m to the left; its dead reckoning starts at its own origin, so in its own
  // frame it is at (s, 0) heading 0 while the truth is (s + 7, 1) in session 1's frame.
  std::vector<DatabaseRow> rows;
  for (int k = 0; k <= 30; ++k) rows.push_back(row(k, 2.0 * k, {2.0 * k, 0, 0}, 1));
  const platform::PlanarPose truth_of_frame2{7.0, 1.0, 0.0};  // session 2's frame in session 1's
  for (int k = 0; k <= 10; ++k) rows.push_back(row(k, 2.0 * k, {2.0 * k, 0, 0}, 2));
  const DatabaseRow& tie_query = rows[31 + 4];  // session 2 at s = 8, truly at x = 15
  const DatabaseRow& query = rows.back();       // session 2 at s = 20, truly at x = 27
  PosePrior prior(PosePriorOptions{});
  // Untied: session 1's odometry frame says nothing of where session 2 is.
  EXPECT_TRUE(prior.candidates(query, rows, rig(), false, 10.0).empty());
  // A closure of session 2's keyframe 4 to session 1's keyframe 7 (x = 14) measures the truth.
  const platform::PlanarPose measured = rows[7].odometry->inverse() * truth_of_frame2 * *tie_query.odometry;
  prior.anchor(tie_query, rows[7], measured.to_pose());
  const auto same = prior.candidates(query, rows, rig(), false, 10.0);
  ASSERT_FALSE(same.empty());
  for (const PriorCandidate& c : same) EXPECT_EQ(rows[c.row].ref.session, 1u);
  // The nearest is session 1's keyframe at x = 26 or 28, and the prior puts the query where it truly is.
  const DatabaseRow& best = rows[same[0].row];
  const platform::PlanarPose truth = best.odometry->inverse() * truth_of_frame2 * *query.odometry;
  EXPECT_NEAR(same[0].T_match_query.x, truth.x, 1e-9);
  EXPECT_NEAR(same[0].T_match_query.y, truth.y, 1e-9);
  EXPECT_LE(std::abs(best.odometry->x - 27.0), 1.0);
  // The window: 2 m + 10 % of the travel since the tie on both sides.
  const double travel = (query.ref.s_m - tie_query.ref.s_m) + std::abs(best.ref.s_m - rows[7].ref.s_m);
  EXPECT_NEAR(same[0].radius_m, 2.0 + 0.1 * travel, 1e-9);
  // An anchor within session 2 does not tie session 1: a fresh prior with only that one names none
  // of session 1's keyframes.
  PosePrior own(PosePriorOptions{});
  own.anchor(query, rows[31 + 2], (rows[31 + 2].odometry->inverse() * *query.odometry).to_pose());
  for (const PriorCandidate& c : own.candidates(query, rows, rig(), false, 10.0))
    EXPECT_EQ(rows[c.row].ref.session, 2u);
}

bool same_candidates(const std::vector<PriorCandidate>& a, const std::vector<PriorCandidate>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (a[i].row != b[i].row || a[i].radius_m != b[i].radius_m || a[i].T_match_query.x != b[i].T_match_query.x)
      return false;
  }
  return true;
}

TEST(RowIndex, ThePriorNamesTheSameCandidatesWithTheIndexAsFromEveryRow) {
  // Two sessions of an out-and-back drive and a long third of unrelated road, every query of the
  // second session against them, before and after anchors (one within the session, one tying it
  // to the first).
  std::vector<DatabaseRow> rows = out_and_back(0);
  for (int k = 0; k < 400; ++k) rows.push_back(row(k, 2.0 * k, {500.0 + 2.0 * k, 300.0, 0.5}, 3));
  const std::size_t second_start = rows.size();
  for (const DatabaseRow& r : out_and_back(0)) {
    DatabaseRow moved = r;
    moved.ref.session = 2;
    moved.odometry = platform::PlanarPose{7.0, -3.0, 0.2} * *r.odometry;
    moved.ref.odometry_yaw_rad = moved.odometry->yaw_rad;
    rows.push_back(moved);
  }
  RowIndex index(8.0);
  for (std::size_t i = 0; i < rows.size(); ++i) index.add(i, rows[i]);
  EXPECT_EQ(index.rows(), rows.size());
  PosePrior prior(PosePriorOptions{});
  auto compare_all = [&](const char* when) {
    int named = 0;
    for (std::size_t q = second_start; q < rows.size(); ++q) {
      for (const bool opposite : {false, true}) {
        for (const bool earlier : {false, true}) {
          const std::span<const DatabaseRow> seen(rows.data(), q);  // the rows before the query
          const auto plain = prior.candidates(rows[q], seen, rig(), opposite, 10.0, earlier);
          const auto indexed = prior.candidates(rows[q], seen, rig(), opposite, 10.0, earlier, &index);
          EXPECT_TRUE(same_candidates(plain, indexed)) << when << ": query " << q << " opposite " << opposite;
          named += static_cast<int>(plain.size());
        }
      }
    }
    return named;
  };
  const int untied = compare_all("untied");
  // Within the session: its keyframe 30 (x = 22 on the way back) to its keyframe 8 (x = 16).
  prior.anchor(rows[second_start + 30], rows[second_start + 8],
               (rows[second_start + 8].odometry->inverse() * *rows[second_start + 30].odometry).to_pose());
  // Across: its keyframe 5 to the first session's keyframe 5 (the same place).
  const platform::PlanarPose frame2_in_1 = platform::PlanarPose{7.0, -3.0, 0.2}.inverse();
  prior.anchor(rows[second_start + 5], rows[5],
               (rows[5].odometry->inverse() * frame2_in_1 * *rows[second_start + 5].odometry).to_pose());
  const int tied = compare_all("tied");
  EXPECT_GT(untied, 0);
  EXPECT_GT(tied, untied) << "the tie to the first session names its keyframes too";
}

TEST(LoopTracking, PredictsTheRecedingKeyframesAfterAnOppositeClosureAndStopsAfterItsWindow) {
  KeyframeDatabase database(4);
  const std::vector<float> d{1, 0, 0, 0};
  for (int k = 0; k <= 20; ++k) database.add({static_cast<std::uint64_t>(k), 1, 2.0 * k, 0, 0}, d);
  VerifiedClosure last;
  last.query.keyframe = 40;
  last.query.session = 1;
  last.query.s_m = 100.0;
  last.match.keyframe = 10;
  last.match.session = 1;
  last.match.s_m = 20.0;
  last.yaw_rad = M_PI;  // facing back: an opposite pass
  KeyframeRef query;
  query.session = 1;
  query.s_m = 104.0;  // 4 m on: the match should be 4 m back along the first pass, s = 16
  const std::vector<QueryView> views{{0, d, nullptr}};
  const auto tracked = tracked_candidates(last, query, database, views, 12.0, 1.0, 30.0);
  ASSERT_FALSE(tracked.empty());
  EXPECT_EQ(database.info(tracked[0].hit.row).s_m, 16.0);
  for (const auto& t : tracked) EXPECT_LE(std::abs(database.info(t.hit.row).s_m - 16.0), 1.0);
  query.s_m = 113.0;
  EXPECT_TRUE(tracked_candidates(last, query, database, views, 12.0, 1.0, 30.0).empty());
  last.yaw_rad = 0;  // a same-direction pass advances with the query
  query.s_m = 104.0;
  const auto advancing = tracked_candidates(last, query, database, views, 12.0, 1.0, 30.0);
  ASSERT_FALSE(advancing.empty());
  EXPECT_EQ(database.info(advancing[0].hit.row).s_m, 24.0);
}

TEST(OdometryConsistency, RefusesAPoseDeadReckoningContradictsAndAHeadingTheLastClosureNearItContradicts) {
  VerificationOptions options;
  OdometryConsistency consistency(options, 1);
  const DatabaseRow match = row(1, 10.0, {10, 0, 0});
  const DatabaseRow query = row(5, 30.0, {30, 0, 0});  // 20 m further along the same line
  const platform::Pose agreeing = platform::PlanarPose{20.0, 0.5, 0}.to_pose();
  EXPECT_EQ(consistency.disagreement(query, match, agreeing), "");
  const platform::Pose far = platform::PlanarPose{1.0, 0.0, 0}.to_pose();  // "1 m apart"
  EXPECT_NE(consistency.disagreement(query, match, far).find("dead reckoning over 20.0 m"),
            std::string::npos);

  // The heading check: after a closure at heading 0, one 3 m later at 40 deg is refused.
  const DatabaseRow next_query = row(6, 33.0, {33, 0, 0});
  const DatabaseRow next_match = row(2, 13.0, {13, 0, 0});
  const platform::Pose turned = platform::PlanarPose{20.0, 0.0, 40 * kDeg}.to_pose();
  // Out of the position check's window, so only the heading speaks.
  VerificationOptions no_position = options;
  no_position.odometry_window_m = 0;
  OdometryConsistency heading_only(no_position, 1);
  heading_only.record(query.ref, match.ref, agreeing);
  EXPECT_NE(heading_only.disagreement(next_query, next_match, turned).find("deg off"), std::string::npos);
  EXPECT_EQ(heading_only.disagreement(next_query, next_match, agreeing), "");
  // A match far along the matched session from the last closure's (60 m): the yaw rate would carry
  // the heading over all that travel, so the check does not speak (nor would it for 40 deg).
  const DatabaseRow far_match = row(30, 70.0, {70, 0, 0});
  EXPECT_EQ(heading_only.disagreement(next_query, far_match, turned), "");
  ASSERT_TRUE(heading_only.last_verified());
  EXPECT_EQ(heading_only.last_verified()->query.keyframe, 5u);
}

}  // namespace
}  // namespace retrace::pipeline
