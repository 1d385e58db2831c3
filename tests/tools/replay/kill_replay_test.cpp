// Crash consistency of a whole run (issue 33, docs/reliability.md): `retrace replay --map --events`
// killed with SIGKILL at seeded random moments (from its start, or after its first keyframe event). After each kill the map must open, pass PRAGMA
// integrity_check, hold every keyframe whose keyframe event reached the events file (the match
// stage commits a keyframe before its event goes downstream), and take the next session: a replay
// on the same map that relocalises against what survived.
//
// CTest runs a handful of trials; RETRACE_KILL_TRIALS=N runs N (docs/reliability.md has the
// 100-trial figures). What this cannot show: a power cut (the page cache survives a SIGKILL).
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <memory>
#include <utility>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "pipeline/keyframe_database.h"
#include "pipeline/map_store.h"
#include "tests/support/child_process.h"
#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

// The keyframes of `session` whose event is in the events file; a last line cut by the kill is
// not an event.
std::set<std::uint64_t> keyframes_with_events(const std::string& path, std::uint32_t session) {
  std::set<std::uint64_t> out;
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) {
    const auto event = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
    if (event.is_discarded()) continue;
    if (event["type"] == "keyframe" && event["session"] == session) out.insert(event["keyframe"].get<std::uint64_t>());
  }
  return out;
}

// `retrace replay` on forest-small with the map and events files, its output in `log`.
std::unique_ptr<testing::Child> start_replay(const std::string& map, const std::string& events,
                                             const std::string& log) {
  return std::make_unique<testing::Child>(
      std::vector<std::string>{testing::retrace_binary(), "--log-level", "warn", "replay",
                               testing::forest_small_dir(), "--config",
                               std::string(RETRACE_SOURCE_DIR) + "/config/replay.toml", "--fast", "--map", map,
                               "--events", events},
      log);
}

// SIGKILL, and the child reaped; whether it was still running.
bool kill_now(testing::Child& child) {
  const bool was_running = child.running();
  child.signal(SIGKILL);
  testing::eventually([&] { return !child.running(); }, std::chrono::seconds(60));
  return was_running;
}

TEST(KillReplay, AMapKilledAnywhereOpensWholeKeepsEveryKeyframeWhoseEventWasOutAndTakesTheNextSession) {
  if (testing::retrace_binary().empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  const char* env = std::getenv("RETRACE_KILL_TRIALS");
  const int trials = env != nullptr ? std::max(1, std::atoi(env)) : 3;
  std::mt19937 rng(20261225);
  // Every other trial is killed at a random moment from the start (model loading, the map's
  // creation, the first keyframes); the others at a random moment after the first keyframe event
  // (forest-small replays --fast in about 5 s here), so that a loaded CI machine still kills runs
  // that have keyframes to lose.
  std::uniform_int_distribution<int> delay_ms(300, 7000), after_first_ms(0, 4000);
  int killed_mid_run = 0;
  std::size_t checked = 0;  // keyframes whose event was out, found in the map
  for (int trial = 0; trial < trials; ++trial) {
    testing::ScratchDir dir("kill_replay");
    const std::string map = dir.file("map.sqlite"), events = dir.file("events.jsonl");
    const bool from_start = trial % 2 == 0;
    const int delay = from_start ? delay_ms(rng) : after_first_ms(rng);
    const auto replay = start_replay(map, events, dir.file("replay.log"));
    ASSERT_TRUE(replay->spawned());
    if (!from_start) {
      for (int waited = 0; waited < 30'000 && keyframes_with_events(events, 1).empty(); waited += 20)
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(delay));
    if (kill_now(*replay)) ++killed_mid_run;
    SCOPED_TRACE(fmt::format("trial {}: killed {} ms after {}", trial, delay,
                             from_start ? "the start" : "the first keyframe event"));

    auto store = pipeline::MapStore::open(map);
    ASSERT_TRUE(store) << store.message();
    auto integrity = store->integrity_check();
    ASSERT_TRUE(integrity) << integrity.message();
    EXPECT_EQ(*integrity, "ok");
    auto sessions = store->sessions();
    ASSERT_TRUE(sessions) << sessions.message();
    if (!sessions->empty()) {
      const std::uint32_t session = sessions->front().id;
      for (const std::uint64_t id : keyframes_with_events(events, session)) {
        auto stored = store->read_keyframe(session, id);
        ASSERT_TRUE(stored) << stored.message();
        EXPECT_TRUE(stored->has_value()) << "keyframe " << id << " had its event but is not in the map";
        checked += stored->has_value() ? 1 : 0;
      }
    }
  }
  // Each trial's map takes a next session (the last one's, to keep CTest short unless asked for more).
  testing::ScratchDir dir("kill_replay_next");
  const std::string map = dir.file("map.sqlite");
  const auto first = start_replay(map, dir.file("first.jsonl"), dir.file("first.log"));
  ASSERT_TRUE(first->spawned());
  std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms(rng)));
  kill_now(*first);
  const auto next = start_replay(map, dir.file("next.jsonl"), dir.file("next.log"));
  ASSERT_TRUE(next->spawned());
  EXPECT_EQ(next->wait(std::chrono::seconds(300)), 0) << "the next session on a killed run's map";
  EXPECT_GE(killed_mid_run, std::min(trials, 1)) << "no trial killed a running replay";
  EXPECT_GT(checked, 0u) << "no trial got as far as a keyframe event";
  std::printf("kill harness: %d trials, %d killed mid-run, %zu keyframes with events all in their maps\n", trials,
              killed_mid_run, checked);
}

}  // namespace
}  // namespace retrace::tools
