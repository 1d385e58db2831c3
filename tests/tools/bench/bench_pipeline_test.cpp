// `retrace bench pipeline` on the forest-small run: the latency report covers every keyframe event,
// its figures are ordered as percentiles must be, and the plot, events and trace are written.
#include <filesystem>
#include <fstream>
#include <iostream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

TEST(BenchPipeline, ReportsTheLatencyOfEveryKeyframe) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  testing::ScratchDir scratch("bench_pipeline");
  const std::string out = scratch.file("out");
  std::string output;
  ASSERT_EQ(testing::run_command(binary + " --log-level warn bench pipeline '" + testing::forest_small_dir() +
                                     "' --fast --out '" + out + "'",
                                 &output),
            0)
      << output;
  std::cout << output;
  EXPECT_NE(output.find("capture_to_event"), std::string::npos) << output;

  int keyframe_events = 0;
  std::ifstream events(out + "/events.jsonl");
  ASSERT_TRUE(events);
  for (std::string line; std::getline(events, line);) {
    keyframe_events += nlohmann::json::parse(line)["type"] == "keyframe" ? 1 : 0;
  }
  ASSERT_GT(keyframe_events, 10);

  std::ifstream f(out + "/latency.json");
  ASSERT_TRUE(f);
  const auto report = nlohmann::json::parse(f);
  EXPECT_DOUBLE_EQ(report["budget_ms"].get<double>(), 100.0);  // config/replay.toml, the default config
  for (const char* stage : {"capture_to_event", "encode", "match", "select"}) {
    SCOPED_TRACE(stage);
    const auto& s = report["stages"][stage];
    EXPECT_EQ(s["count"].get<int>(), keyframe_events);
    EXPECT_LE(s["p50_ms"].get<double>(), s["p90_ms"].get<double>());
    EXPECT_LE(s["p90_ms"].get<double>(), s["p99_ms"].get<double>());
    EXPECT_LE(s["p99_ms"].get<double>(), s["max_ms"].get<double>() * 1.01);  // histogram bucket rounding
  }
  // Capture to event includes encoding.
  EXPECT_GE(report["stages"]["capture_to_event"]["p50_ms"].get<double>(),
            report["stages"]["encode"]["p50_ms"].get<double>());
  EXPECT_LE(report["deadline_misses"].get<int>(), keyframe_events);
  EXPECT_TRUE(std::filesystem::exists(out + "/latency.png")) << output;
  EXPECT_GT(std::filesystem::file_size(out + "/trace.json"), 100U);
}

}  // namespace
}  // namespace retrace::tools
