// Opposite-direction loop closures from the forward stereo camera, end to end: forest-small (seed 7,
// the CTest fixture) is driven out and back, so every revisit faces the other way, and its road
// texture repeats every 8 m (the preset sets no [terrain] ground_detail): the look-alike trap of the
// road-surface check (docs/verification.md). Replayed with the shipped default config and with the
// road-surface check on, the structure check must close at least one opposite revisit, and no
// accepted opposite closure may be wrong by its published pose (the pose rule of `retrace eval loop`).
// Both configs run the shipped int8 models, and the run's summary names the engines.
#include <fstream>
#include <string>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

std::string source_path(const std::string& relative) {
  return std::string(RETRACE_SOURCE_DIR) + "/" + relative;
}

// The accepted closures of one direction, as `retrace eval loop` scores a stepped replay's events.
nlohmann::json accepted_closures(const std::string& config, const std::string& direction) {
  const std::string binary = testing::retrace_binary();
  testing::ScratchDir dir("opposite_closures");
  const std::string events = dir.file("events.jsonl");
  std::string output;
  int rc = testing::run_command(
      fmt::format("'{}' --log-level warn replay '{}' --config '{}' --fast --stepped --events '{}'", binary,
                  testing::forest_small_dir(), source_path(config), events),
      &output);
  EXPECT_EQ(rc, 0) << output;
  // The shipped configs run the int8 models on oneDNN (issue 30), and the summary says so.
  EXPECT_NE(output.find("engines: place: int8-onednn"), std::string::npos) << output;
  EXPECT_NE(output.find("; pose: int8-onednn"), std::string::npos) << output;
  rc = testing::run_command(fmt::format("'{}' --log-level warn eval loop '{}' '{}' --out '{}'", binary,
                                        events, testing::forest_small_dir(), dir.file("loop")),
                            &output);
  EXPECT_EQ(rc, 0) << output;
  std::ifstream in(dir.file("loop") + "/loop_eval.json");
  EXPECT_TRUE(in) << output;
  return in ? nlohmann::json::parse(in)["accepted"][direction] : nlohmann::json{};
}

void expect_right_opposite_closures_only(const std::string& config) {
  if (testing::retrace_binary().empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  const nlohmann::json opposite = accepted_closures(config, "opposite");
  ASSERT_TRUE(opposite.is_object());
  EXPECT_GE(opposite["accepted"].get<int>(), 1) << "no opposite revisit closed";
  EXPECT_EQ(opposite["pose"]["correct"].get<int>(), opposite["accepted"].get<int>())
      << "wrong opposite closures accepted: " << opposite.dump();
}

TEST(OppositeClosures, TheDefaultConfigClosesOppositeRevisitsOnARepeatingRoadAndNoneWrong) {
  expect_right_opposite_closures_only("config/replay.toml");
}

TEST(OppositeClosures, WithTheRoadSurfaceCheckOnTooNoLookAlikeIsAccepted) {
  expect_right_opposite_closures_only("config/replay-ground.toml");
}

}  // namespace
}  // namespace retrace::tools
