// The method end to end, as a user replays a run: `retrace replay --stepped` with the bundled models
// and config/replay.toml on a forest run with same-direction revisits (config/worlds/
// forest-small-twice.toml, a seed no model or threshold was made from). Every accepted loop closure
// must be right by the pose rule (tools/eval/closure_truth.h: its published relative pose within
// 1.5 m / 10 deg of ground truth), its direction label must agree with ground truth, and the
// replay's own summary must count the same.
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "drivers/recording/recording.h"
#include "tests/support/test_support.h"
#include "tools/eval/closure_truth.h"
#include "tools/eval/loop_eval.h"

namespace retrace::tools::eval {
namespace {

namespace fs = std::filesystem;

TEST(ShippedModels, SteppedReplayAcceptsOnlyClosuresWhosePoseGroundTruthConfirms) {
  const std::string binary = testing::retrace_binary();
  ASSERT_FALSE(binary.empty()) << "RETRACE_BIN is not set";
  const fs::path source = fs::path(testing::test_data_dir()) / ".." / "..";
  testing::ScratchDir dir("replay_truth");
  const std::string run = dir.file("run");
  std::string output;
  ASSERT_EQ(testing::run_command(binary + " --log-level warn synth --world '" +
                                     (source / "config" / "worlds" / "forest-small-twice.toml").string() +
                                     "' --seed 3 --out '" + run + "'",
                                 &output),
            0)
      << output;
  const std::string events_file = dir.file("events.jsonl");
  output.clear();
  ASSERT_EQ(testing::run_command(binary + " --log-level warn replay '" + run + "' --config '" +
                                     (source / "config" / "replay.toml").string() + "' --stepped --events '" +
                                     events_file + "'",
                                 &output),
            0)
      << output;

  auto recording = drivers::recording::Recording::open(run);
  ASSERT_TRUE(recording) << recording.message();
  auto hfov = groundtruth_hfov(recording->info());
  ASSERT_TRUE(hfov) << hfov.message();
  std::ifstream in(events_file);
  std::stringstream text;
  text << in.rdbuf();
  auto log = parse_event_log(text.str(), events_file);
  ASSERT_TRUE(log) << log.message();

  const ClosureTruthOptions options;
  int accepted = 0;
  int same_accepted = 0;
  int pose_right = 0;
  for (const auto& closure : log->loop_closures) {
    if (!closure.accepted) continue;
    ++accepted;
    same_accepted += closure.direction == pipeline::Direction::kSame;
    const ClosureTruth truth = judge_closure(closure, recording->groundtruth(), *hfov, options);
    ASSERT_TRUE(truth.has_truth);
    EXPECT_TRUE(truth.pose_ok) << "query " << closure.query.keyframe << " match " << closure.match.keyframe
                               << ": pose " << truth.translation_error_m << " m, " << truth.rotation_error_deg
                               << " deg off (" << closure.pose_source << ", " << closure.reason << ")";
    EXPECT_TRUE(truth.direction_label_ok) << "query " << closure.query.keyframe;
    pose_right += truth.pose_ok;
  }
  // The second pass in the first pass's direction revisits most of the road: geometry must find it.
  EXPECT_GE(same_accepted, 8) << output;
  EXPECT_EQ(pose_right, accepted);

  // The replay's summary counts the same closures by the same rule.
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      output, m, std::regex(R"(same +accepted (\d+), rejected \d+;.*?(\d+) by the pose rule)")))
      << output;
  EXPECT_EQ(std::stoi(m[1]), same_accepted);
  EXPECT_EQ(std::stoi(m[2]), same_accepted);
}

}  // namespace
}  // namespace retrace::tools::eval
