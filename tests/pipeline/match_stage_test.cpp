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
