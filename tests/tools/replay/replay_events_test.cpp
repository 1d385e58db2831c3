// The events a replay produces, before and after a change: forest-small (seed 7, the CTest fixture)
// replayed `--fast --stepped` (one thread, time order: docs/architecture.md, "Data flow") through
// the shipped models on bit-exact engines (the integer int8 reference for config/replay.toml, which
// names the int8 files, the fp32 reference for no-verification.toml, which names the fp32 ones),
// compared line by line with the files checked in beside this test. Two runs: config/replay.toml
// (the demo's config, PnP verification) and no-verification.toml (confidence sharing alone, so the
// pose regressor poses the accepted closures). A refactor that changes any event fails here.
//
// What is compared: every event with its timing fields removed (`latency_ms`, and the stats
// events' `deadline_misses`, which count wall-clock latencies), numbers with 6 significant digits
// (so the last bits of a float, which may differ with another OpenCV or CPU dispatch, do not
// matter; any real change does). The expected files hold for x86-64 builds without -march, like
// tests/models/shipped_outputs_test.cpp. After an intended change of the events, regenerate them
// with RETRACE_UPDATE_EVENTS=1 ctest --preset ci -R replay_events and review the diff.
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

constexpr bool kEventsHold =
#if defined(__x86_64__) && !defined(__AVX__) && !defined(__FMA__)
    true;
#else
    false;
#endif

std::string source_path(const std::string& relative) {
  return std::string(RETRACE_SOURCE_DIR) + "/" + relative;
}

void round_numbers(nlohmann::json& value) {
  if (value.is_number_float()) {
    value = std::stod(fmt::format("{:.6g}", value.get<double>()));
  } else if (value.is_structured()) {
    for (auto& item : value) round_numbers(item);
  }
}

// One line per event, timing removed, keys sorted (nlohmann's object order), numbers rounded.
std::vector<std::string> normalised_events(const std::string& path) {
  std::ifstream in(path);
  EXPECT_TRUE(in) << path;
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(in, line)) {
    auto event = nlohmann::json::parse(line);
    event.erase("latency_ms");
    if (event.value("type", "") == "stats") event.erase("deadline_misses");
    round_numbers(event);
    lines.push_back(event.dump());
  }
  return lines;
}

std::vector<std::string> read_lines(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(in, line)) lines.push_back(line);
  return lines;
}

// `exercised`: a text some event must contain, so the run covers what it is there for. `engine`:
// a bit-exact one (the fp32 reference, or the integer int8 reference for the int8 files the shipped
// configs name), so the events hold on every x86-64 CPU.
void expect_events(const std::string& config, const std::string& engine, const std::string& expected_file,
                   const std::string& exercised) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  if (!kEventsHold) GTEST_SKIP() << "the expected events are of x86-64 SSE2 builds";
  testing::ScratchDir dir("replay_events");
  const std::string events = dir.file("events.jsonl");
  std::string output;
  const int rc =
      testing::run_command(fmt::format("'{}' --log-level warn replay '{}' --config '{}' --engine {} "
                                       "--fast --stepped --events '{}'",
                                       binary, testing::forest_small_dir(), source_path(config), engine, events),
                           &output);
  ASSERT_EQ(rc, 0) << output;
  const std::vector<std::string> got = normalised_events(events);
  EXPECT_TRUE(
      std::any_of(got.begin(), got.end(), [&](const std::string& e) { return e.find(exercised) != e.npos; }))
      << "no event has " << exercised;
  const std::string expected_path = source_path(expected_file);
  if (std::getenv("RETRACE_UPDATE_EVENTS") != nullptr) {
    std::ofstream out(expected_path);
    for (const auto& line : got) out << line << '\n';
    GTEST_SKIP() << "wrote " << expected_path;
  }
  const std::vector<std::string> want = read_lines(expected_path);
  ASSERT_FALSE(want.empty()) << expected_path << " is missing or empty";
  for (std::size_t i = 0; i < std::min(got.size(), want.size()); ++i) {
    ASSERT_EQ(got[i], want[i]) << "event " << i + 1 << " differs from " << expected_file;
  }
  EXPECT_EQ(got.size(), want.size()) << "events, against " << expected_file;
}

TEST(ReplayEvents, DemoConfigWithPnpVerification) {
  expect_events("config/replay.toml", "int8-reference", "tests/tools/replay/replay.expected.jsonl",
                R"("method":"pnp")");
}

TEST(ReplayEvents, ConfidenceSharingAloneWithThePoseRegressor) {
  expect_events("tests/tools/replay/no-verification.toml", "reference",
                "tests/tools/replay/no-verification.expected.jsonl", R"("pose_source":"regressor")");
}

}  // namespace
}  // namespace retrace::tools
