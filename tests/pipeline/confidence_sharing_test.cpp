#include "pipeline/confidence_sharing.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace retrace::pipeline {
namespace {

using ::testing::HasSubstr;

Candidate make(std::uint64_t query, double query_s, std::uint64_t match, double match_s, double score = 0.7,
               std::uint32_t session = 1) {
  return Candidate{query, query_s, match, session, match_s, score};
}

// Runs a candidate and returns the decision about that candidate itself.
Decision final_of(ConfidenceSharing& rule, const Candidate& c, std::vector<Decision>* all = nullptr) {
  auto decisions = rule.judge(c);
  if (all != nullptr) *all = decisions;
  EXPECT_FALSE(decisions.empty());
  return decisions.back();
}

TEST(ConfidenceSharing, SameDirectionRunBootstrapsThenAccepts) {
  ConfidenceSharing rule;
  Decision first = final_of(rule, make(1, 100, 11, 10));
  EXPECT_EQ(first.verdict, Verdict::kTentative);
  // 2 m on is within tol_abs: it agrees, but says nothing about direction, so it confirms nothing.
  std::vector<Decision> all;
  EXPECT_EQ(final_of(rule, make(2, 102, 12, 12), &all).verdict, Verdict::kTentative);
  EXPECT_EQ(all.size(), 1u);

  Decision third = final_of(rule, make(3, 106, 13, 16), &all);
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0].candidate.query, 1u);  // the confirmed ones come first, oldest first
  EXPECT_EQ(all[1].candidate.query, 2u);
  for (const auto& d : all) {
    EXPECT_EQ(d.verdict, Verdict::kAccepted);
    EXPECT_EQ(d.direction, Direction::kSame);
  }
  EXPECT_THAT(third.reason, HasSubstr("confirms 2 tentative"));

  Decision fourth = final_of(rule, make(4, 110, 14, 20));
  EXPECT_EQ(fourth.verdict, Verdict::kAccepted);
  EXPECT_EQ(fourth.direction, Direction::kSame);
  EXPECT_THAT(fourth.reason, HasSubstr("agrees with"));
}

TEST(ConfidenceSharing, FollowersMatchedToOneKeyframeConfirmNothing) {
  // A keyframe many views resemble (the start of the route, say) is matched again and again while
  // the vehicle moves on: every pair is within tolerance, none says the matches move with the query.
  ConfidenceSharing rule;
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(final_of(rule, make(i, 100 + 2.0 * i, 7, 50)).verdict, Verdict::kTentative) << i;
  }
  for (const auto& d : rule.finish()) EXPECT_EQ(d.verdict, Verdict::kRejected);
}

TEST(ConfidenceSharing, TentativesConfirmedTogetherMustAgreeWithEachOther) {
  ConfidenceSharing rule;
  final_of(rule, make(1, 100, 5, 10));  // a hub: the same keyframe for queries 5 m apart, which
  final_of(rule, make(2, 105, 5, 10));  // contradict each other (5 m > 3 + 1.25 m)
  // Agrees with each in isolation (12 and 7 m travelled, 9 m between the matches, tolerances 6 and
  // 4.75 m), but only the newer is confirmed with it, since 1 and 2 contradict each other.
  std::vector<Decision> all;
  final_of(rule, make(3, 112, 6, 19), &all);
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].candidate.query, 2u);
  EXPECT_EQ(all[0].verdict, Verdict::kAccepted);
  EXPECT_EQ(all[1].candidate.query, 3u);
}

TEST(ConfidenceSharing, OppositeDirectionPassAgreesByAbsoluteDistance) {
  ConfidenceSharing rule;
  final_of(rule, make(1, 200, 50, 80));
  final_of(rule, make(2, 204, 48, 76));
  Decision d = final_of(rule, make(3, 208, 46, 72));
  EXPECT_EQ(d.verdict, Verdict::kAccepted);
  EXPECT_EQ(d.direction, Direction::kOpposite);
}

TEST(ConfidenceSharing, OutlierAmidGoodMatchesIsRejectedAndTheRunContinues) {
  ConfidenceSharing rule;
  for (int i = 0; i < 4; ++i) final_of(rule, make(i, 100 + 4 * i, 10 + i, 10 + 4 * i));
  Decision outlier = final_of(rule, make(10, 116, 99, 300));
  EXPECT_EQ(outlier.verdict, Verdict::kRejected);
  EXPECT_THAT(outlier.reason, HasSubstr("contradicts query"));
  Decision next = final_of(rule, make(11, 120, 15, 30));
  EXPECT_EQ(next.verdict, Verdict::kAccepted);
}

TEST(ConfidenceSharing, ATieBetweenAgreeingAndContradictingNeighboursIsRejected) {
  // The same keyframe matched as the vehicle moves on: each step is within tolerance of the last,
  // but not of the one before. One neighbour for and one against is not agreement.
  ConfidenceSharing rule;
  ASSERT_EQ(final_of(rule, make(1, 100, 7, 10, 0.95)).verdict, Verdict::kAccepted);  // tau_strong
  ASSERT_EQ(final_of(rule, make(2, 102.4, 7, 10)).verdict, Verdict::kAccepted);       // 2.4 m: within 3.6
  const Decision d = final_of(rule, make(3, 104.8, 7, 10));  // 2.4 m from 2, but 4.8 m from 1 (> 4.2)
  EXPECT_EQ(d.verdict, Verdict::kRejected);
  EXPECT_THAT(d.reason, HasSubstr("1 of 2 neighbours disagree"));
}

TEST(ConfidenceSharing, AConsistentRunOutvotesAWrongEarlyAcceptance) {
  ConfidenceSharing rule;
  // A wrong strong match is accepted alone at the start ...
  ASSERT_EQ(final_of(rule, make(1, 100, 90, 400, 0.95)).verdict, Verdict::kAccepted);
  // ... then the true opposite-direction pass begins: each contradicts query 1 and is rejected ...
  EXPECT_EQ(final_of(rule, make(2, 104, 20, 80)).verdict, Verdict::kRejected);
  EXPECT_EQ(final_of(rule, make(3, 108, 21, 76)).verdict, Verdict::kRejected);
  // ... until two rejected candidates agree with the third in a known direction: it relocalises.
  Decision d = final_of(rule, make(4, 112, 22, 72));
  EXPECT_EQ(d.verdict, Verdict::kAccepted);
  EXPECT_EQ(d.direction, Direction::kOpposite);
  EXPECT_THAT(d.reason, HasSubstr("relocalised"));
  EXPECT_THAT(d.reason, HasSubstr("contradicts query 1"));
  // The run is now the neighbourhood: the pass goes on accepted, the old hypothesis is gone.
  Decision next = final_of(rule, make(5, 116, 23, 68));
  EXPECT_EQ(next.verdict, Verdict::kAccepted);
  EXPECT_THAT(next.reason, HasSubstr("agrees with"));
  EXPECT_EQ(final_of(rule, make(6, 120, 91, 404)).verdict, Verdict::kRejected);

  // With relocalise_support = 0 the early acceptance keeps its veto.
  ConfidenceOptions options;
  options.relocalise_support = 0;
  ConfidenceSharing stubborn(options);
  final_of(stubborn, make(1, 100, 90, 400, 0.95));
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(final_of(stubborn, make(2 + i, 104 + 4.0 * i, 20 + i, 80 - 4.0 * i)).verdict, Verdict::kRejected);
  }
}

TEST(ConfidenceSharing, WrongDirectionWithRightDistanceIsRejected) {
  ConfidenceSharing rule;
  final_of(rule, make(1, 100, 1, 10));
  final_of(rule, make(2, 104, 2, 14));
  ASSERT_EQ(final_of(rule, make(3, 108, 3, 18)).direction, Direction::kSame);
  // 4 m travelled, match 4 m away but behind: an opposite-direction jump is inconsistent.
  Decision d = final_of(rule, make(4, 112, 4, 14));
  EXPECT_EQ(d.verdict, Verdict::kRejected);
  EXPECT_THAT(d.reason, HasSubstr("direction"));
}

TEST(ConfidenceSharing, StrongScoreIsAcceptedAloneButWeakOneExpires) {
  ConfidenceOptions options;
  options.neighbour_window_m = 20;
  ConfidenceSharing rule(options);
  Decision strong = final_of(rule, make(1, 100, 1, 10, 0.95));
  EXPECT_EQ(strong.verdict, Verdict::kAccepted);
  EXPECT_THAT(strong.reason, HasSubstr("tau_strong"));

  ConfidenceSharing fresh(options);
  EXPECT_EQ(final_of(fresh, make(1, 100, 1, 10)).verdict, Verdict::kTentative);
  auto expired = fresh.advance(125);
  ASSERT_EQ(expired.size(), 1u);
  EXPECT_EQ(expired[0].verdict, Verdict::kRejected);
  EXPECT_THAT(expired[0].reason, HasSubstr("expired"));
}

TEST(ConfidenceSharing, InconsistentFollowerDoesNotConfirmATentative) {
  ConfidenceSharing rule;
  final_of(rule, make(1, 100, 1, 10));
  std::vector<Decision> all;
  Decision d = final_of(rule, make(2, 104, 2, 90), &all);
  EXPECT_EQ(d.verdict, Verdict::kTentative);
  EXPECT_EQ(all.size(), 1u);
  auto rest = rule.finish();
  ASSERT_EQ(rest.size(), 2u);
  for (const auto& r : rest) EXPECT_EQ(r.verdict, Verdict::kRejected);
}

TEST(ConfidenceSharing, ScoreBelowTauIsRejected) {
  ConfidenceSharing rule;
  Decision d = final_of(rule, make(1, 100, 1, 10, 0.1));
  EXPECT_EQ(d.verdict, Verdict::kRejected);
  EXPECT_THAT(d.reason, HasSubstr("below tau"));
}

TEST(ConfidenceSharing, MatchesInAnotherSessionAreNotComparedAcrossSessions) {
  ConfidenceSharing rule;
  final_of(rule, make(1, 100, 1, 10, 0.7, 1));
  final_of(rule, make(2, 104, 2, 14, 0.7, 1));
  // Same travelled distances but in session 2: nobody to ask there, so it waits.
  Decision d = final_of(rule, make(3, 108, 3, 500, 0.7, 2));
  EXPECT_EQ(d.verdict, Verdict::kTentative);
}

TEST(ConfidenceOptions, ConfigErrorsNameKeyAndLine) {
  auto config = platform::Config::parse("[confidence]\ntau = 0.8\ntau_strong = 0.5\n", "vehicle.toml");
  ASSERT_TRUE(config.ok());
  ConfidenceOptions options;
  auto status = load_options(*config->root().table("confidence"), options);
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), HasSubstr("vehicle.toml:3"));
  EXPECT_THAT(status.message(), HasSubstr("confidence.tau_strong"));

  auto typo = platform::Config::parse("[confidence]\nneighbors = 3\n", "vehicle.toml");
  ASSERT_TRUE(typo.ok());
  auto typo_status = load_options(*typo->root().table("confidence"), options);
  ASSERT_FALSE(typo_status.ok());
  EXPECT_THAT(typo_status.message(), HasSubstr("unknown key 'confidence.neighbors'"));
}

}  // namespace
}  // namespace retrace::pipeline
