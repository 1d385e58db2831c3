#include "platform/telemetry.h"

#include <algorithm>
#include <set>
#include <thread>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "platform/text.h"
#include "tests/support/test_support.h"

namespace retrace::platform {
namespace {

TEST(LatencyHistogram, PercentilesOfOneToThousandAreExact) {
  LatencyHistogram h;
  // Recorded in a shuffled order: the histogram must not depend on it.
  std::vector<TimeNs> values(1000);
  for (int i = 0; i < 1000; ++i) values[static_cast<std::size_t>(i)] = i + 1;
  auto rng = testing::seeded_rng(71);
  std::shuffle(values.begin(), values.end(), rng);
  for (TimeNs v : values) h.record(v);
  EXPECT_EQ(h.count(), 1000u);
  EXPECT_EQ(h.min(), 1);
  EXPECT_EQ(h.max(), 1000);
  EXPECT_DOUBLE_EQ(h.mean(), 500.5);
  EXPECT_EQ(h.percentile(0), 1);
  EXPECT_EQ(h.percentile(50), 500);
  EXPECT_EQ(h.percentile(90), 900);
  EXPECT_EQ(h.percentile(99), 990);
  EXPECT_EQ(h.percentile(99.9), 999);
  EXPECT_EQ(h.percentile(100), 1000);
}

TEST(LatencyHistogram, BucketsAreContiguousAndWithinTheErrorBound) {
  // Every bucket's lowest value maps back to it, and the bucket after starts right after it ends.
  for (std::size_t b = 0; b + 1 < 27'000; ++b) {
    ASSERT_EQ(LatencyHistogram::bucket_of(LatencyHistogram::bucket_lowest(b)), b);
    ASSERT_EQ(LatencyHistogram::bucket_of(LatencyHistogram::bucket_lowest(b + 1) - 1), b);
  }
  auto rng = testing::seeded_rng(72);
  std::uniform_int_distribution<TimeNs> any(0, (TimeNs{1} << 36) - 1);
  for (int i = 0; i < 100'000; ++i) {
    const TimeNs v = any(rng);
    const TimeNs low = LatencyHistogram::bucket_lowest(LatencyHistogram::bucket_of(v));
    ASSERT_LE(low, v);
    ASSERT_LE(static_cast<double>(v - low), static_cast<double>(v) * LatencyHistogram::kRelativeError) << v;
  }
}

TEST(LatencyHistogram, PercentilesOfAWideDistributionStayWithinTheBound) {
  // Log-uniform latencies from 10 µs to 10 s: the reported percentile is never above the exact one
  // and at most 0.1 % below it.
  auto rng = testing::seeded_rng(73);
  std::uniform_real_distribution<double> exponent(4.0, 10.0);
  std::vector<TimeNs> values;
  LatencyHistogram h;
  for (int i = 0; i < 20'000; ++i) {
    values.push_back(static_cast<TimeNs>(std::pow(10.0, exponent(rng))));
    h.record(values.back());
  }
  std::sort(values.begin(), values.end());
  for (double p : {1.0, 10.0, 50.0, 90.0, 99.0, 99.9}) {
    const auto rank = static_cast<std::size_t>(std::ceil(p * static_cast<double>(values.size()) / 100.0 - 1e-9));
    const TimeNs exact = values[rank - 1];
    const TimeNs got = h.percentile(p);
    EXPECT_LE(got, exact) << "p" << p;
    EXPECT_GE(static_cast<double>(got), static_cast<double>(exact) * (1 - LatencyHistogram::kRelativeError)) << "p" << p;
  }
  EXPECT_EQ(h.max(), values.back());
}

TEST(LatencyHistogram, MergeEqualsRecordingEverythingInOne) {
  auto rng = testing::seeded_rng(74);
  std::exponential_distribution<double> latency(1.0 / 20e6);  // mean 20 ms
  LatencyHistogram a, b, all;
  for (int i = 0; i < 5000; ++i) {
    const auto v = static_cast<TimeNs>(latency(rng));
    (i % 3 == 0 ? a : b).record(v);
    all.record(v);
  }
  LatencyHistogram merged;
  merged.merge(a);
  merged.merge(b);
  EXPECT_EQ(merged.count(), all.count());
  EXPECT_EQ(merged.min(), all.min());
  EXPECT_EQ(merged.max(), all.max());
  EXPECT_DOUBLE_EQ(merged.mean(), all.mean());
  for (double p : {50.0, 90.0, 99.0}) EXPECT_EQ(merged.percentile(p), all.percentile(p)) << p;
}

TEST(LatencyHistogram, HugeAndNegativeValuesAreClampedButMaxStaysExact) {
  LatencyHistogram h;
  h.record(-5);
  h.record(TimeNs{1} << 40);
  EXPECT_EQ(h.min(), 0);
  EXPECT_EQ(h.max(), TimeNs{1} << 40);
  EXPECT_EQ(h.percentile(100), TimeNs{1} << 40);
  EXPECT_EQ(h.percentile(50), 0);
}

TEST(LatencyProfile, CountsDeadlineMissesDropsAndQueueDepths) {
  LatencyProfile profile(100 * kNsPerMs);
  for (int i = 1; i <= 200; ++i) {
    profile.record("encode", i * kNsPerMs / 10);       // 0.1 .. 20 ms
    profile.record_event(i * kNsPerMs);                // 1 .. 200 ms: 100 of them over budget
  }
  profile.count_drop("frames", 3);
  profile.count_drop("frames");
  for (std::uint64_t d : {1u, 4u, 2u, 1u}) profile.record_queue_depth("frames", d);
  const LatencyReport report = profile.report();
  EXPECT_EQ(report.events, 200u);
  EXPECT_EQ(report.deadline_misses, 100u);
  ASSERT_EQ(report.stages.size(), 2u);
  EXPECT_EQ(report.stages[0].first, "encode");
  EXPECT_EQ(report.stages[1].first, LatencyProfile::kCaptureToEvent);
  const LatencySummary& e2e = report.stages[1].second;
  EXPECT_NEAR(e2e.p50_ms, 100.0, 100.0 * LatencyHistogram::kRelativeError);
  EXPECT_NEAR(e2e.p99_ms, 198.0, 198.0 * LatencyHistogram::kRelativeError);
  EXPECT_DOUBLE_EQ(e2e.max_ms, 200.0);
  EXPECT_NEAR(e2e.mean_ms, 100.5, 1e-9);
  const QueueStats& q = report.queues.at("frames");
  EXPECT_EQ(q.dropped, 4u);
  EXPECT_EQ(q.depth_max, 4u);
  EXPECT_DOUBLE_EQ(q.depth_mean(), 2.0);

  const std::string table = format_table(report);
  EXPECT_NE(table.find("encode"), std::string::npos) << table;
  EXPECT_NE(table.find("capture_to_event"), std::string::npos) << table;
  EXPECT_NE(table.find("deadline misses: 100 of 200"), std::string::npos) << table;

  const auto json = nlohmann::json::parse(to_json(report));
  EXPECT_EQ(json["deadline_misses"], 100);
  EXPECT_EQ(json["events"], 200);
  EXPECT_DOUBLE_EQ(json["budget_ms"].get<double>(), 100.0);
  EXPECT_EQ(json["stages"]["encode"]["count"], 200);
  EXPECT_DOUBLE_EQ(json["stages"]["capture_to_event"]["max_ms"].get<double>(), 200.0);
  EXPECT_EQ(json["queues"]["frames"]["dropped"], 4);
}

TEST(TraceWriter, WritesCompleteEventsFromSeveralThreadsThatParseBack) {
  testing::ScratchDir dir("trace");
  const std::string path = dir.file("trace.json");
  auto trace = TraceWriter::open(path);
  ASSERT_TRUE(trace) << trace.message();
  constexpr int kThreads = 4;
  constexpr int kEvents = 3000;  // enough to cross the writer's flush threshold several times
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      (*trace)->name_thread("worker \"" + std::to_string(t) + "\"");
      for (int i = 0; i < kEvents; ++i) {
        const TimeNs start = 1'000'000'000LL * t + 1'234'567LL * i;
        (*trace)->complete(t % 2 == 0 ? "encode" : "match", start, 2'500 + i, static_cast<std::uint64_t>(i));
      }
    });
  }
  for (auto& thread : threads) thread.join();
  {
    LatencyProfile profile;
    TraceSpan span(trace->get(), &profile, "regress", 77);
  }
  ASSERT_TRUE((*trace)->close());

  const auto text = read_file(path);
  ASSERT_TRUE(text.has_value());
  const auto events = nlohmann::json::parse(*text);
  ASSERT_TRUE(events.is_array());
  ASSERT_EQ(events.size(), static_cast<std::size_t>(kThreads * (kEvents + 1) + 1));
  std::set<int> tids;
  std::set<std::string> thread_names;
  std::map<int, int> next_index_per_tid;
  int regress = 0;
  for (const auto& e : events) {
    ASSERT_TRUE(e.contains("ph") && e.contains("pid") && e.contains("tid")) << e.dump();
    const int tid = e["tid"].get<int>();
    if (e["ph"] == "M") {
      EXPECT_EQ(e["name"], "thread_name");
      thread_names.insert(e["args"]["name"].get<std::string>());
      continue;
    }
    ASSERT_EQ(e["ph"], "X") << e.dump();
    if (e["name"] == "regress") {
      ++regress;
      EXPECT_EQ(e["args"]["keyframe"], 77);
      continue;
    }
    tids.insert(tid);
    // Events of one thread appear in the order it wrote them, with µs timestamps to the ns.
    const int i = e["args"]["keyframe"].get<int>();
    EXPECT_EQ(i, next_index_per_tid[tid]++);
    const double ts = e["ts"].get<double>();
    EXPECT_NEAR(std::fmod(ts, 1000.0 * 1000.0), std::fmod(1234.567 * i, 1e6), 1e-3) << e.dump();
    EXPECT_NEAR(e["dur"].get<double>(), (2'500 + i) / 1000.0, 1e-9) << e.dump();
  }
  EXPECT_EQ(tids.size(), static_cast<std::size_t>(kThreads));
  EXPECT_EQ(thread_names.count("worker \"2\""), 1u);
  EXPECT_EQ(regress, 1);
}

TEST(TraceWriter, ATraceCutOffBeforeCloseIsStillAnArrayOfWholeEvents) {
  testing::ScratchDir dir("trace_cut");
  const std::string path = dir.file("trace.json");
  auto trace = TraceWriter::open(path);
  ASSERT_TRUE(trace);
  for (int i = 0; i < 2000; ++i) (*trace)->complete("encode", i * 1000, 500, static_cast<std::uint64_t>(i));
  // Without close(): what a crash leaves is whatever was flushed; the format lets a viewer add ']'.
  auto text = read_file(path);
  ASSERT_TRUE(text.has_value());
  ASSERT_GT(text->size(), 2u) << "nothing was streamed before close";
  std::string repaired = *text;
  while (!repaired.empty() && (repaired.back() == ',' || repaired.back() == '\n')) repaired.pop_back();
  const auto events = nlohmann::json::parse(repaired + "]");
  EXPECT_GT(events.size(), 0u);
  EXPECT_LT(events.size(), 2000u);
}

TEST(TraceWriter, AnUnwritablePathIsAnErrorNamingIt) {
  auto trace = TraceWriter::open("/nonexistent-dir/trace.json");
  ASSERT_FALSE(trace);
  EXPECT_NE(trace.message().find("/nonexistent-dir/trace.json"), std::string::npos) << trace.message();
}

TEST(MemorySampler, ReportsStartPeakEndAndTheSlopePerCount) {
  MemorySampler sampler;
  EXPECT_EQ(sampler.report().samples, 0U);
  // 1000 bytes per count plus noise that averages out, and a peak in the middle.
  sampler.add(0, 50000);
  sampler.add(10, 60500);
  sampler.add(20, 69500);
  sampler.add(30, 80000);
  const auto report = sampler.report();
  EXPECT_EQ(report.samples, 4U);
  EXPECT_EQ(report.start_bytes, 50000U);
  EXPECT_EQ(report.peak_bytes, 80000U);
  EXPECT_EQ(report.end_bytes, 80000U);
  EXPECT_NEAR(report.growth_bytes_per_count, 990.0, 1e-9);  // least squares of the four points

  MemorySampler one;
  one.add(5, 1000);
  EXPECT_EQ(one.report().growth_bytes_per_count, 0.0) << "one sample has no slope";
}

TEST(MemorySampler, SamplesThisProcess) {
  const auto bytes = resident_bytes();
  ASSERT_TRUE(bytes.has_value()) << "/proc/self/statm unreadable";
  EXPECT_GT(*bytes, 1U << 20);  // a running test binary holds more than 1 MiB
  MemorySampler sampler;
  ASSERT_TRUE(sampler.sample(0));
  std::vector<char> touched(64U << 20, 1);     // 64 MiB written: resident
  const volatile char* keep = touched.data();  // the volatile read keeps the buffer from being elided
  EXPECT_EQ(keep[touched.size() / 2], 1);
  ASSERT_TRUE(sampler.sample(1));
  EXPECT_GE(sampler.report().end_bytes, sampler.report().start_bytes + (60U << 20));
}

}  // namespace
}  // namespace retrace::platform
