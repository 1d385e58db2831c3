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

  std::vector<Decision> all;
  Decision second = final_of(rule, make(2, 102, 12, 12), &all);
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].candidate.query, 1u);  // the tentative one is confirmed first
  EXPECT_EQ(all[0].verdict, Verdict::kAccepted);
  EXPECT_EQ(second.verdict, Verdict::kAccepted);
  EXPECT_EQ(second.direction, Direction::kUnknown);  // 2 m apart is within tol_abs: no direction yet

  Decision third = final_of(rule, make(3, 106, 13, 16));
  EXPECT_EQ(third.verdict, Verdict::kAccepted);
  EXPECT_EQ(third.direction, Direction::kSame);
  EXPECT_THAT(third.reason, HasSubstr("agrees with"));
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
