// The match stage on hand-made keyframes: a revisit far enough along the route is matched, and the
// branch vectors it hands to the regress stage are the encoder's, kept in fp16 (half the memory of a
// keyframe, within fp16's rounding of the original).
#include "pipeline/stages.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

namespace retrace::pipeline {
namespace {

EncodedKeyframe keyframe(std::uint64_t id, double s_m, std::vector<float> descriptor, std::vector<float> branch) {
  EncodedKeyframe k;
  k.ref.keyframe = id;
  k.ref.session = 1;
  k.ref.s_m = s_m;
  k.ref.t_ns = static_cast<platform::TimeNs>(id) * 1'000'000'000;
  k.descriptor = std::move(descriptor);
  k.branch = std::move(branch);
  return k;
}

std::vector<float> random_vector(std::mt19937& rng, std::size_t n, float scale) {
  std::normal_distribution<float> d(0.0F, scale);
  std::vector<float> v(n);
  for (auto& x : v) x = d(rng);
  return v;
}

std::vector<float> unit(std::vector<float> v) {
  double norm = 0;
  for (float x : v) norm += double(x) * x;
  for (auto& x : v) x = static_cast<float>(x / std::sqrt(norm));
  return v;
}

TEST(MatchStage, HandsTheRegressorTheBranchVectorsInHalfPrecision) {
  constexpr std::size_t kDim = 64;
  constexpr std::size_t kBranch = 25088;  // VGG16 conv5 at 224²
  std::mt19937 rng(5);
  MatchOptions match;
  match.min_database = 1;
  MatchStage stage(match, ConfidenceOptions{}, kDim, 1);

  const auto place = unit(random_vector(rng, kDim, 1.0F));
  const auto first_branch = random_vector(rng, kBranch, 3.0F);
  const auto again_branch = random_vector(rng, kBranch, 3.0F);
  stage.process(keyframe(0, 0.0, place, first_branch));
  stage.process(keyframe(1, 40.0, unit(random_vector(rng, kDim, 1.0F)), random_vector(rng, kBranch, 3.0F)));
  // The same place 100 m on: score 1 >= tau_strong, accepted with no neighbours.
  MatchedKeyframe out = stage.process(keyframe(2, 100.0, place, again_branch));
  ASSERT_EQ(out.closures.size(), 1u);
  ASSERT_TRUE(out.closures[0].accepted) << out.closures[0].reason;
  EXPECT_EQ(out.closures[0].match.keyframe, 0u);
  ASSERT_TRUE(out.pose_inputs[0].has_value());
  const auto& [query, matched] = *out.pose_inputs[0];
  ASSERT_EQ(query.size(), kBranch);
  ASSERT_EQ(matched.size(), kBranch);
  double worst = 0;
  bool any_rounded = false;
  for (std::size_t i = 0; i < kBranch; ++i) {
    for (const auto& [kept, original] : {std::pair{query[i], again_branch[i]}, std::pair{matched[i], first_branch[i]}}) {
      worst = std::max(worst, std::abs(double(kept) - original) / std::max(1e-3, std::abs(double(original))));
      any_rounded = any_rounded || kept != original;
    }
  }
  EXPECT_LE(worst, 1.0 / 2048);  // fp16: 11 significant bits
  EXPECT_TRUE(any_rounded);      // it is fp16, not fp32 under another name

  // A keyframe costs its database row plus 2 bytes per branch value, not 4.
  EXPECT_GE(stage.bytes_per_keyframe(), stage.database().bytes_per_row() + 2 * kBranch);
  EXPECT_LT(stage.bytes_per_keyframe(), stage.database().bytes_per_row() + 3 * kBranch);
}

}  // namespace
}  // namespace retrace::pipeline

namespace retrace::pipeline {
namespace {

// The match stage's decision on what confidence sharing accepted but no geometry proved
// (MatchStage::settle), one outcome each: keyframes without features, so no check can verify, a
// first pass along s = 0..20 m and a second one back over it from s = 100 m.
std::vector<float> between(std::size_t dim, std::size_t place, float share) {
  std::vector<float> v(dim, 0.0F);
  v[place] = share;
  v[dim - 1] = std::sqrt(1.0F - share * share);  // a direction no keyframe has
  return v;
}

struct SettleRun {
  std::vector<LoopClosureEvent> events;
};

// `stride`: keyframes of the first pass between two queries of the second (their travel too).
SettleRun drive_back(bool accept_opposite, int back_keyframes, int stride = 1) {
  constexpr std::size_t kDim = 32;
  MatchOptions match;
  match.min_database = 1;
  VerificationOptions verification;
  verification.accept_opposite = accept_opposite;
  const PinholeCamera cam{320, 320, 319.5, 239.5, {0, 0, 0, 0, 0}};
  MatchStage stage(match, ConfidenceOptions{}, kDim, 1, verification, &cam);
  for (std::uint64_t k = 0; k <= 10; ++k) {
    std::vector<float> d(kDim, 0.0F);
    d[k] = 1.0F;
    stage.process(keyframe(k, 2.0 * static_cast<double>(k), d, {}));
  }
  SettleRun run;
  // Back: each query's nearest keyframe recedes along the first pass (score 0.8, under tau_strong).
  for (int i = 0; i < back_keyframes; ++i) {
    const auto out =
        stage.process(keyframe(20 + static_cast<std::uint64_t>(i), 100.0 + 2.0 * stride * i,
                               between(kDim, static_cast<std::size_t>(10 - stride * i), 0.8F), {}));
    run.events.insert(run.events.end(), out.closures.begin(), out.closures.end());
  }
  return run;
}

TEST(MatchStageSettle, AnOppositeAcceptanceWithoutAReceedingSequenceIsRejectedAndRevoked) {
  // Two queries 4 m apart (matches 4 m apart, so confidence sharing knows the direction): the
  // first is tentative, the second confirms it; a run of two over 4 m is no receding sequence.
  const SettleRun run = drive_back(false, 2, 2);
  ASSERT_EQ(run.events.size(), 2u);
  for (const auto& e : run.events) {
    EXPECT_FALSE(e.accepted);
    EXPECT_EQ(e.view, Direction::kOpposite);
    EXPECT_EQ(e.verification.method, "sequence");
    EXPECT_NE(e.reason.find("without a receding sequence"), std::string::npos) << e.reason;
  }
}

TEST(MatchStageSettle, AReceedingSequenceBacksAnOppositeClosureThatIsHeldBackByDefaultAndAcceptedOnRequest) {
  const SettleRun held = drive_back(false, 5);
  const auto backed = std::ranges::find_if(
      held.events, [](const LoopClosureEvent& e) { return e.reason.find("held back") != std::string::npos; });
  ASSERT_NE(backed, held.events.end()) << "no sequence-backed opposite candidate";
  EXPECT_FALSE(backed->accepted);
  EXPECT_GE(backed->verification.sequence_matches, 3);
  EXPECT_TRUE(std::ranges::none_of(held.events, [](const LoopClosureEvent& e) { return e.accepted; }));

  const SettleRun published = drive_back(true, 5);
  const auto accepted =
      std::ranges::find_if(published.events, [](const LoopClosureEvent& e) { return e.accepted; });
  ASSERT_NE(accepted, published.events.end());
  EXPECT_EQ(accepted->direction, Direction::kOpposite);
  EXPECT_EQ(accepted->verification.method, "sequence");
  EXPECT_GE(accepted->verification.sequence_m, 6.0);
}

TEST(MatchStageSettle, AStrongScoreThatGeometryCannotProveIsRejectedAndVouchesForNothing) {
  constexpr std::size_t kDim = 32;
  MatchOptions match;
  match.min_database = 1;
  const PinholeCamera cam{320, 320, 319.5, 239.5, {0, 0, 0, 0, 0}};
  MatchStage stage(match, ConfidenceOptions{}, kDim, 1, VerificationOptions{}, &cam);
  std::vector<float> place(kDim, 0.0F);
  place[3] = 1.0F;
  stage.process(keyframe(0, 0.0, place, {}));
  // The same place 100 m on, score 1 >= tau_strong: confidence sharing accepts it alone, but with
  // verification on and nothing to verify with, the acceptance is overruled.
  const MatchedKeyframe out = stage.process(keyframe(1, 100.0, place, {}));
  ASSERT_EQ(out.closures.size(), 1u);
  EXPECT_FALSE(out.closures[0].accepted);
  EXPECT_NE(out.closures[0].reason.find("not verified geometrically: no features to check"),
            std::string::npos)
      << out.closures[0].reason;
  // Revoked: a next query that agrees with it (2 m on, the same keyframe, score 0.8) is judged
  // without it as a neighbour, so it is held as tentative and settles nothing now. Had the overruled
  // acceptance stayed a neighbour, confidence sharing would accept this one at once, and the event
  // (overruled again) would be here.
  std::vector<float> next(kDim, 0.0F);
  next[3] = 0.8F;
  next[kDim - 1] = 0.6F;
  const MatchedKeyframe after = stage.process(keyframe(2, 102.0, next, {}));
  EXPECT_TRUE(after.closures.empty()) << after.closures.size() << " events: " << after.closures[0].reason;
}

}  // namespace
}  // namespace retrace::pipeline
