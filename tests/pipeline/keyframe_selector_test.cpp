#include "pipeline/keyframe_selector.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace retrace::pipeline {
namespace {

TEST(KeyframeSelector, OneKeyframeEverySpacingOfTravel) {
  KeyframeSelector selector(KeyframeOptions{2.0});
  std::vector<double> chosen;
  // 10 fps at 1.5 m/s, with a 3 s stop in the middle.
  double s = 0;
  for (int frame = 0; frame < 200; ++frame) {
    if (frame < 80 || frame >= 110) s += 0.15;
    if (selector.offer(s)) chosen.push_back(s);
  }
  ASSERT_GE(chosen.size(), 2u);
  EXPECT_DOUBLE_EQ(chosen.front(), 0.15);
  for (std::size_t i = 1; i < chosen.size(); ++i) {
    EXPECT_GE(chosen[i] - chosen[i - 1], 2.0 - 1e-9);
    EXPECT_LT(chosen[i] - chosen[i - 1], 2.0 + 0.15 + 1e-9);
  }
  EXPECT_EQ(chosen.size(), static_cast<std::size_t>(1 + (s - 0.15) / 2.0 + 1e-9));
}

TEST(KeyframeSelector, StandingStillAddsNothing) {
  KeyframeSelector selector;
  EXPECT_TRUE(selector.offer(5.0));
  for (int i = 0; i < 100; ++i) EXPECT_FALSE(selector.offer(5.0));
}

TEST(KeyframeOptions, RejectsNonPositiveSpacingWithLine) {
  auto config = platform::Config::parse("[keyframe]\nspacing_m = 0\n", "v.toml");
  ASSERT_TRUE(config.ok());
  KeyframeOptions options;
  auto status = load_options(*config->root().table("keyframe"), options);
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), ::testing::HasSubstr("v.toml:2"));
}

}  // namespace
}  // namespace retrace::pipeline
