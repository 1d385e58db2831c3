// The look-alike rule of opposite-direction closures (pipeline/opposite_evidence.h), one test per
// outcome: a lone hypothesis is held and lapses; two agreeing checks of consecutive keyframes are
// accepted; two road-surface hypotheses never confirm each other (a repeating texture recedes as
// consistently as the truth); two checks of one keyframe that agree are accepted at once; an
// accepted closure vouches for agreeing ones (and says which of a keyframe's hypotheses it would)
// and refuses one a texture period away, saying by how much; a held
// hypothesis that two later ones contradict is refused.
#include "pipeline/opposite_evidence.h"

#include <cmath>

#include <gtest/gtest.h>

namespace retrace::pipeline {
namespace {

// The vehicle drives back along y = 0 facing -x; the first pass was along +x. A query at travelled
// distance s (from 100 m on) is at x = 200 - s. `offset_m` shifts where the check puts it along the
// road (a look-alike).
OppositeHypothesis at(std::uint64_t query, double s, std::string source, double offset_m = 0.0) {
  OppositeHypothesis h;
  h.candidate.query = query;
  h.candidate.query_s = s;
  h.candidate.match = 1000 + query;
  h.candidate.match_session = 1;
  h.source = std::move(source);
  // Dead reckoning of this session, drifted 5 m and 3 deg from the truth: only differences count.
  const platform::PlanarPose truth{200.0 - s, 0.0, M_PI};
  h.query_odometry = platform::PlanarPose{5.0, -2.0, 3 * M_PI / 180} * truth;
  h.located = platform::PlanarPose{truth.x + offset_m, truth.y, truth.yaw_rad};
  return h;
}

TEST(OppositeEvidence, ALoneHypothesisIsHeldAndLapsesWhenNothingConfirmsIt) {
  OppositeEvidence evidence{OppositeEvidenceOptions{}};
  EXPECT_TRUE(evidence.offer(100, at(1, 100, "structure")).empty());
  EXPECT_TRUE(evidence.offer(102, std::nullopt).empty());
  EXPECT_TRUE(evidence.offer(106, std::nullopt).empty());  // confirm_m = 6: still in time
  const auto lapsed = evidence.offer(106.5, std::nullopt);
  ASSERT_EQ(lapsed.size(), 1u);
  EXPECT_FALSE(lapsed[0].accepted);
  EXPECT_EQ(lapsed[0].hypothesis.candidate.query, 1u);
  EXPECT_NE(lapsed[0].reason.find("not confirmed"), std::string::npos) << lapsed[0].reason;
  // And at the end of a run too.
  OppositeEvidence at_end{OppositeEvidenceOptions{}};
  at_end.offer(100, at(1, 100, "structure"));
  ASSERT_EQ(at_end.finish().size(), 1u);
}

TEST(OppositeEvidence, TwoAgreeingChecksOfConsecutiveKeyframesAreBothAccepted) {
  OppositeEvidence evidence{OppositeEvidenceOptions{}};
  evidence.offer(100, at(1, 100, "structure"));
  const auto verdicts = evidence.offer(102, at(2, 102, "structure"));
  ASSERT_EQ(verdicts.size(), 2u);
  EXPECT_EQ(verdicts[0].hypothesis.candidate.query, 1u);
  EXPECT_EQ(verdicts[1].hypothesis.candidate.query, 2u);
  EXPECT_TRUE(verdicts[0].accepted && verdicts[1].accepted);
  EXPECT_NE(verdicts[0].reason.find("confirmed by the structure check of keyframe 2"), std::string::npos)
      << verdicts[0].reason;
}

TEST(OppositeEvidence, TwoRoadSurfaceHypothesesDoNotConfirmEachOther) {
  // One texture period (8 m) off, receding with the drive like the truth: consistent, and wrong.
  OppositeEvidence evidence{OppositeEvidenceOptions{}};
  evidence.offer(100, at(1, 100, "ground", 8.0));
  EXPECT_TRUE(evidence.offer(102, at(2, 102, "ground", 8.0)).empty());
  const auto end = evidence.finish();
  ASSERT_EQ(end.size(), 2u);
  EXPECT_FALSE(end[0].accepted || end[1].accepted);
}

TEST(OppositeEvidence, TwoChecksOfOneKeyframeThatAgreeAreAcceptedAtOnceAndDisagreeingOnesAreHeld) {
  OppositeEvidence agreeing{OppositeEvidenceOptions{}};
  const auto now = agreeing.offer(100, at(1, 100, "structure"), at(1, 100, "ground", 0.3));
  ASSERT_EQ(now.size(), 1u);
  EXPECT_TRUE(now[0].accepted);
  EXPECT_NE(now[0].reason.find("the ground check agrees"), std::string::npos) << now[0].reason;

  OppositeEvidence disagreeing{OppositeEvidenceOptions{}};
  EXPECT_TRUE(disagreeing.offer(100, at(1, 100, "structure"), at(1, 100, "ground", 8.0)).empty());
}

TEST(OppositeEvidence, AnAcceptedClosureVouchesForAgreeingOnesAndRefusesALookAlikeOnePeriodAway) {
  OppositeEvidenceOptions options;
  OppositeEvidence evidence{options};
  evidence.offer(100, at(1, 100, "structure"));
  ASSERT_EQ(evidence.offer(102, at(2, 102, "structure")).size(), 2u);
  const auto next = evidence.offer(104, at(3, 104, "ground"));
  ASSERT_EQ(next.size(), 1u);
  EXPECT_TRUE(next[0].accepted) << next[0].reason;
  const auto look_alike = evidence.offer(106, at(4, 106, "ground", 8.0));
  ASSERT_EQ(look_alike.size(), 1u);
  EXPECT_FALSE(look_alike[0].accepted);
  EXPECT_NE(look_alike[0].reason.find("contradicts the opposite closure of keyframe 3"), std::string::npos)
      << look_alike[0].reason;
  // The reason says by how much: the look-alike sits 8 m along the road from the truth.
  EXPECT_NE(look_alike[0].reason.find("8.00 m and 0.0 deg"), std::string::npos) << look_alike[0].reason;
  // Before offering, the match stage asks which of a keyframe's hypotheses the track vouches for.
  EXPECT_TRUE(evidence.tracking_agrees(108, at(6, 108, "structure")));
  EXPECT_FALSE(evidence.tracking_agrees(108, at(6, 108, "structure", 8.0)));
  EXPECT_FALSE(evidence.tracking_agrees(104 + options.track_m + 1, at(6, 104 + options.track_m + 1, "structure")));
  // Beyond track_m of travel the accepted closure no longer speaks: a new hypothesis is held.
  EXPECT_TRUE(
      evidence.offer(104 + options.track_m + 1, at(5, 104 + options.track_m + 1, "structure", 8.0)).empty());
}

TEST(OppositeEvidence, AHeldHypothesisThatTwoLaterOnesContradictIsRefused) {
  OppositeEvidence evidence{OppositeEvidenceOptions{}};
  evidence.offer(100, at(1, 100, "structure", 8.0));
  EXPECT_TRUE(evidence.offer(102, at(2, 102, "structure")).empty());  // disagrees with 1: held too
  const auto verdicts = evidence.offer(104, at(3, 104, "structure"));
  ASSERT_EQ(verdicts.size(), 3u);
  EXPECT_EQ(verdicts[0].hypothesis.candidate.query, 1u);
  EXPECT_FALSE(verdicts[0].accepted);
  EXPECT_NE(verdicts[0].reason.find("contradicted"), std::string::npos) << verdicts[0].reason;
  EXPECT_TRUE(verdicts[1].accepted && verdicts[2].accepted);
  EXPECT_EQ(verdicts[1].hypothesis.candidate.query, 2u);
}

TEST(OppositeEvidenceOptions, ConfigErrorsNameTheKey) {
  auto config = platform::Config::parse("[evidence]\nconfirm_m = -1\n", "test.toml");
  ASSERT_TRUE(config.ok()) << config.message();
  OppositeEvidenceOptions options;
  const auto status = load_options(*config->root().table("evidence"), options);
  ASSERT_FALSE(status);
  EXPECT_NE(status.message().find("confirm_m"), std::string::npos) << status.message();
  auto unknown = platform::Config::parse("[evidence]\nconfirm = 3\n", "test.toml");
  ASSERT_TRUE(unknown.ok());
  const auto unknown_status = load_options(*unknown->root().table("evidence"), options);
  ASSERT_FALSE(unknown_status);
  EXPECT_NE(unknown_status.message().find("confirm"), std::string::npos) << unknown_status.message();
}

}  // namespace
}  // namespace retrace::pipeline
