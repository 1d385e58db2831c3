// `retrace bench pipeline` on the forest-small run: the latency report covers every keyframe event,
// its figures are ordered as percentiles must be, and the plot, events and trace are written;
// `--repeat 2` plays the run twice and the memory report brackets the run.
#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

// Runs `retrace bench pipeline --fast` on forest-small with `extra` flags into `out`; the output.
std::string bench(const std::string& binary, const std::string& out, const std::string& extra = "") {
  std::string output;
  const int rc =
      testing::run_command(binary + " --log-level warn bench pipeline '" + testing::forest_small_dir() +
                               "' --fast " + extra + " --out '" + out + "'",
                           &output);
  EXPECT_EQ(rc, 0) << output;
  std::cout << output;
  return output;
}

// The keyframe events in out/events.jsonl, in order.
std::vector<nlohmann::json> keyframe_events_json(const std::string& out) {
  std::vector<nlohmann::json> keyframes;
  std::ifstream events(out + "/events.jsonl");
  EXPECT_TRUE(events) << out;
  for (std::string line; std::getline(events, line);) {
    auto event = nlohmann::json::parse(line);
    if (event["type"] == "keyframe") keyframes.push_back(std::move(event));
  }
  return keyframes;
}

// The s_m of each keyframe event, in order.
std::vector<double> keyframe_distances(const std::string& out) {
  std::vector<double> s;
  for (const auto& e : keyframe_events_json(out)) s.push_back(e["s_m"].get<double>());
  return s;
}

// Keyframe events whose capture-to-event latency exceeds `budget_ms`.
int keyframes_over(const std::string& out, double budget_ms) {
  int over = 0;
  for (const auto& e : keyframe_events_json(out)) over += e["latency_ms"]["total"].get<double>() > budget_ms ? 1 : 0;
  return over;
}

nlohmann::json latency_report(const std::string& out) {
  std::ifstream f(out + "/latency.json");
  EXPECT_TRUE(f) << out;
  return f ? nlohmann::json::parse(f) : nlohmann::json::object();
}

TEST(BenchPipeline, ReportsTheLatencyOfEveryKeyframe) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  testing::ScratchDir scratch("bench_pipeline");
  const std::string out = scratch.file("out");
  const std::string output = bench(binary, out);
  EXPECT_NE(output.find("capture_to_event"), std::string::npos) << output;

  const int keyframe_events = static_cast<int>(keyframe_distances(out).size());
  ASSERT_GT(keyframe_events, 10);

  const auto report = latency_report(out);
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
  // Where encoding's time goes, per keyframe: its steps (the default config runs the place CNN, the
  // thumbnail, features with stereo depth and, once per metre, the wait for the structure's block
  // matching; no pose branch with verification on, and no further views with one camera) add up to
  // the encode stage's own span, but for the microseconds of handing the frame back. The block
  // matching runs beside them: its own span lies inside encode's, and the wait is no longer.
  int structure_keyframes = 0;
  for (const auto& e : keyframe_events_json(out)) {
    const auto& ms = e["latency_ms"];
    double steps = 0;
    for (const char* step : {"encode.place", "encode.thumbnail", "encode.geometry"}) {
      ASSERT_TRUE(ms.contains(step)) << step << " in " << ms.dump();
      steps += ms[step].get<double>();
    }
    EXPECT_FALSE(ms.contains("encode.views")) << ms.dump();
    for (const char* step : {"encode.pose", "encode.structure_wait"}) steps += ms.value(step, 0.0);
    EXPECT_LE(steps, ms["encode"].get<double>() + 1e-6) << ms.dump();
    EXPECT_GT(steps, ms["encode"].get<double>() - 0.2) << ms.dump();
    EXPECT_EQ(ms.contains("encode.structure"), ms.contains("encode.structure_wait")) << ms.dump();
    if (ms.contains("encode.structure")) {
      ++structure_keyframes;
      EXPECT_LE(ms["encode.structure"].get<double>(), ms["encode"].get<double>() + 1e-6) << ms.dump();
      EXPECT_LE(ms["encode.structure_wait"].get<double>(), ms["encode.structure"].get<double>() + 1e-6)
          << ms.dump();
    }
  }
  EXPECT_GT(structure_keyframes, 0);
  // A deadline miss is a keyframe whose capture-to-event time exceeds the budget: the report's
  // count is the number of keyframe events whose latency_ms.total says so, whatever the machine's
  // load made those times. Both come from the same measurement, so they agree exactly.
  EXPECT_EQ(report["events"].get<int>(), keyframe_events);
  EXPECT_EQ(report["deadline_misses"].get<int>(), keyframes_over(out, report["budget_ms"].get<double>()));
  // The same work alone, step by step (a stepped replay): the same keyframes, each step measured.
  EXPECT_NE(output.find("where the time goes"), std::string::npos) << output;
  ASSERT_TRUE(report.contains("alone")) << report.dump();
  for (const char* step : {"encode", "encode.place", "encode.geometry", "match"}) {
    SCOPED_TRACE(step);
    EXPECT_EQ(report["alone"]["stages"][step]["count"].get<int>(), keyframe_events);
    EXPECT_GT(report["alone"]["stages"][step]["p50_ms"].get<double>(), 0.0);
  }
  EXPECT_TRUE(std::filesystem::exists(out + "/latency.png")) << output;
  EXPECT_GT(std::filesystem::file_size(out + "/trace.json"), 100U);
}

TEST(BenchPipeline, RepeatPlaysTheRecordingAgainAndReportsMemory) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  testing::ScratchDir scratch("bench_pipeline_repeat");
  const std::string once = scratch.file("once");
  const std::string twice = scratch.file("twice");
  bench(binary, once);
  const std::string output = bench(binary, twice, "--repeat 2");
  EXPECT_NE(output.find("memory (resident"), std::string::npos) << output;

  const auto single = keyframe_distances(once);
  const auto repeated = keyframe_distances(twice);
  ASSERT_GT(single.size(), 10U);
  // Twice the keyframes: the second pass is selected like the first (one either way where the
  // spacing falls across the seam between passes).
  EXPECT_NEAR(static_cast<double>(repeated.size()), 2.0 * static_cast<double>(single.size()), 1.0);
  // Travelled distance keeps increasing through the second pass, to about twice the first's.
  for (std::size_t i = 1; i < repeated.size(); ++i)
    ASSERT_GE(repeated[i], repeated[i - 1]) << "keyframe " << i;
  EXPECT_GT(repeated.back(), 1.9 * single.back());

  const auto report = latency_report(twice);
  ASSERT_TRUE(report.contains("memory")) << report.dump();
  const auto& memory = report["memory"];
  EXPECT_EQ(report["repeat"].get<int>(), 2);
  EXPECT_EQ(memory["keyframes"].get<std::size_t>(), repeated.size());
  // A sample at the start, one every 10 keyframes, one at the end.
  EXPECT_GE(memory["samples"].get<std::size_t>(), 2 + repeated.size() / 10);
  const auto start = memory["rss_start_bytes"].get<std::uint64_t>();
  const auto peak = memory["rss_peak_bytes"].get<std::uint64_t>();
  const auto end = memory["rss_end_bytes"].get<std::uint64_t>();
  EXPECT_GT(start, 1U << 20);  // a process with models loaded holds more than 1 MiB
  EXPECT_LE(start, peak);
  EXPECT_LE(end, peak);
  // int8 codes padded to 64 bytes, plus scale, norm, info and index entry: more than one row's 64.
  EXPECT_GT(memory["database_bytes_per_keyframe"].get<std::size_t>(), 64U);
}

// Busy workers beside the run change its timing, never its results: replayed --fast (backpressure,
// reproducible) the run under load emits the same keyframes and closures as the idle one, and the
// report compares the two.
TEST(BenchPipeline, InterferenceRunsTheSameReplayAgainBesideBusyWorkersAndComparesItWithIdle) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  testing::ScratchDir scratch("bench_pipeline_interference");
  const std::string out = scratch.file("out");
  const std::string output = bench(binary, out, "--no-alone --interference 1");
  EXPECT_NE(output.find("under interference: 1 busy worker"), std::string::npos) << output;
  EXPECT_NE(output.find("p99 load/idle"), std::string::npos) << output;

  const auto report = latency_report(out);
  ASSERT_TRUE(report.contains("interference")) << report.dump();
  const auto& loaded = report["interference"];
  EXPECT_EQ(loaded["workers"].get<int>(), 1);
  EXPECT_GT(loaded["worker_cpu_s"].get<double>(), 0.0) << "the worker must have run";
  EXPECT_EQ(loaded["events"].get<std::uint64_t>(), report["events"].get<std::uint64_t>());

  auto lines = [](const std::string& path, const std::string& type) {
    std::vector<std::string> kept;
    std::ifstream in(path);
    for (std::string line; std::getline(in, line);) {
      auto event = nlohmann::json::parse(line);
      if (event["type"] != type) continue;
      event.erase("latency_ms");
      event.erase("t_wall");
      kept.push_back(event.dump());
    }
    return kept;
  };
  for (const char* type : {"keyframe", "loop_closure"}) {
    const auto idle = lines(out + "/events.jsonl", type);
    EXPECT_FALSE(std::string(type) == "keyframe" && idle.empty());
    EXPECT_EQ(idle, lines(out + "/interference-events.jsonl", type)) << type;
  }
}

}  // namespace
}  // namespace retrace::tools
