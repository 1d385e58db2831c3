// The method end to end, as a user replays a run: `retrace replay --stepped` on the forest-small
// recording with the bundled models (config/replay.toml) must find opposite-direction loop closures
// that ground truth confirms: the two cameras face each other's way back at the same place, or at one
// in view ahead within the backward window (mine::closure_rejection, the rule training pairs follow).
// The test judges the events itself from groundtruth.tum and checks that the replay's own summary
// reports the same count.
#include <filesystem>
#include <fstream>
#include <regex>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "drivers/recording/recording.h"
#include "tests/support/test_support.h"
#include "tools/mine/mining.h"

namespace retrace::tools::mine {
namespace {

namespace fs = std::filesystem;

TEST(ShippedModels, SteppedReplayFindsOppositeDirectionClosuresThatGroundTruthConfirms) {
  const std::string binary = testing::retrace_binary();
  ASSERT_FALSE(binary.empty()) << "RETRACE_BIN is not set";
  const std::string config = (fs::path(testing::test_data_dir()) / ".." / ".." / "config" / "replay.toml").string();
  testing::ScratchDir dir("replay_truth");
  const std::string events_file = dir.file("events.jsonl");
  std::string output;
  const int rc = testing::run_command(binary + " --log-level warn replay '" + testing::forest_small_dir() +
                                          "' --config '" + config + "' --stepped --events '" + events_file + "'",
                                      &output);
  ASSERT_EQ(rc, 0) << output;

  auto recording = drivers::recording::Recording::open(testing::forest_small_dir());
  ASSERT_TRUE(recording) << recording.message();
  ASSERT_TRUE(recording->has_groundtruth());
  const auto& info = recording->info();
  const double hfov = horizontal_fov(info.cameras[static_cast<std::size_t>(
      std::max(0, recording->camera_index(info.groundtruth_frame)))]);

  int opposite_accepted = 0;
  int opposite_true = 0;
  std::ifstream events(events_file);
  ASSERT_TRUE(events) << events_file;
  for (std::string line; std::getline(events, line);) {
    const auto event = nlohmann::json::parse(line);
    if (event["type"] != "loop_closure" || !event["accepted"].get<bool>() || event["direction"] != "opposite") {
      continue;
    }
    ++opposite_accepted;
    auto query = recording->groundtruth().at(event["query"]["t_ns"].get<std::int64_t>());
    auto match = recording->groundtruth().at(event["match"]["t_ns"].get<std::int64_t>());
    ASSERT_TRUE(query && match) << line;
    const std::string why = closure_rejection(*query, *match, ClosureDirection::kOpposite, hfov, MineOptions{});
    if (why.empty()) {
      ++opposite_true;
    } else {
      std::cout << "not confirmed (" << why << "): " << line << "\n";
    }
  }
  EXPECT_GE(opposite_true, 1) << opposite_accepted << " opposite-direction closures accepted\n" << output;

  // The replay's summary counts the same closures the same way.
  std::smatch m;
  ASSERT_TRUE(std::regex_search(output, m, std::regex(R"(opposite +accepted (\d+), rejected \d+; (\d+) of)"))) << output;
  EXPECT_EQ(std::stoi(m[1]), opposite_accepted);
  EXPECT_EQ(std::stoi(m[2]), opposite_true);
}

}  // namespace
}  // namespace retrace::tools::mine
