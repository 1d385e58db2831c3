// A full disk under `retrace replay --map --events` (docs/deployment.md, "A full or failing disk"):
// forest-small (seed 7) replayed with no file allowed past 160 KiB (`ulimit -f`, SIGXFSZ ignored so
// a write fails with EFBIG as on a full disk). The map fills first; the run must go on localising,
// say in a "health" event and in its summary what the map could not keep, and exit non-zero. The
// same replay with room for everything exits 0 and reports nothing.
#include <fstream>
#include <string>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

struct Replay {
  int rc = 0;
  std::string output;
  std::vector<nlohmann::json> health;
  std::size_t keyframe_events = 0;
};

Replay replay_with_file_limit(const std::string& limit_kib) {
  testing::ScratchDir dir("full_disk");
  Replay r;
  r.rc = testing::run_command(
      fmt::format("trap '' XFSZ; ulimit -f {}; exec '{}' --log-level warn replay '{}' --config '{}/config/replay.toml' "
                  "--fast --stepped --map '{}' --events '{}' 2>&1",
                  limit_kib, testing::retrace_binary(), testing::forest_small_dir(), RETRACE_SOURCE_DIR,
                  dir.file("map.sqlite"), dir.file("events.jsonl")),
      &r.output);
  std::ifstream in(dir.file("events.jsonl"));
  for (std::string line; std::getline(in, line);) {
    const auto event = nlohmann::json::parse(line);
    if (event["type"] == "health") r.health.push_back(event);
    if (event["type"] == "keyframe") ++r.keyframe_events;
  }
  return r;
}

TEST(FullDisk, TheRunGoesOnSaysWhatTheMapLostAndExitsNonZero) {
  if (testing::retrace_binary().empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  const Replay full = replay_with_file_limit("160");
  EXPECT_NE(full.rc, 0) << full.output;
  EXPECT_NE(full.output.find("LOST"), std::string::npos) << full.output;
  ASSERT_GE(full.health.size(), 2u) << full.output;
  EXPECT_EQ(full.health.front()["writer"], "map");
  EXPECT_EQ(full.health.front()["state"], "failing");
  EXPECT_FALSE(full.health.front()["message"].get<std::string>().empty());
  EXPECT_EQ(full.health.back()["state"], "final");
  EXPECT_GT(full.health.back()["lost"].get<int>(), 0);

  const Replay roomy = replay_with_file_limit("unlimited");
  EXPECT_EQ(roomy.rc, 0) << roomy.output;
  EXPECT_TRUE(roomy.health.empty());
  EXPECT_EQ(roomy.output.find("LOST"), std::string::npos) << roomy.output;
  // Localising went on: every keyframe of the roomy run has its event in the full one too.
  EXPECT_EQ(full.keyframe_events, roomy.keyframe_events);
}

}  // namespace
}  // namespace retrace::tools
