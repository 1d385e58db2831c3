#include "pipeline/run_state.h"

#include <algorithm>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <sys/resource.h>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "tests/pipeline/map_store_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

constexpr platform::TimeNs kMs = platform::kNsPerMs;
using map_test::synthetic_keyframe;

TEST(CameraGapTracker, GoodFramesOpenNoGap) {
  CameraGapTracker gaps;
  for (std::uint64_t i = 0; i < 5; ++i)
    EXPECT_FALSE(gaps.on_frame(i, static_cast<platform::TimeNs>(i) * 100 * kMs));
  EXPECT_FALSE(gaps.in_gap());
  EXPECT_EQ(gaps.frame_errors(), 0u);
  EXPECT_EQ(gaps.camera_dropped(), 0u);
}

TEST(CameraGapTracker, FailedReadsOpenOneGapThatTheNextFrameCloses) {
  CameraGapTracker gaps;
  EXPECT_FALSE(gaps.on_frame(0, 1000 * kMs));
  EXPECT_TRUE(gaps.on_error());   // opens
  EXPECT_FALSE(gaps.on_error());  // same gap
  EXPECT_FALSE(gaps.on_error());
  EXPECT_TRUE(gaps.in_gap());
  const auto closed = gaps.on_frame(4, 1400 * kMs);
  ASSERT_TRUE(closed);
  EXPECT_DOUBLE_EQ(closed->gap_ms, 400.0);
  EXPECT_EQ(closed->errors, 3u);
  EXPECT_FALSE(gaps.in_gap());
  EXPECT_EQ(gaps.frame_errors(), 3u);
  // Sequence 1..3 were the failed reads, not frames the camera lost.
  EXPECT_EQ(gaps.camera_dropped(), 0u);
  // A second gap counts its own errors.
  EXPECT_TRUE(gaps.on_error());
  const auto again = gaps.on_frame(6, 1600 * kMs);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->errors, 1u);
  EXPECT_DOUBLE_EQ(again->gap_ms, 200.0);
  EXPECT_EQ(gaps.frame_errors(), 4u);
}

TEST(CameraGapTracker, SequenceGapsBeyondTheFailedReadsAreCameraDrops) {
  CameraGapTracker gaps;
  gaps.on_frame(10, 0);
  gaps.on_frame(13, 100 * kMs);  // 11 and 12 lost by the driver
  EXPECT_EQ(gaps.camera_dropped(), 2u);
  gaps.on_error();
  gaps.on_frame(20, 200 * kMs);  // 14..19: one failed read, five lost
  EXPECT_EQ(gaps.camera_dropped(), 7u);
  gaps.on_frame(21, 300 * kMs);
  EXPECT_EQ(gaps.camera_dropped(), 7u);
}

TEST(StatsTimer, DueEveryIntervalFromTheFirstTime) {
  StatsTimer timer(1.0);
  EXPECT_FALSE(timer.due(5'000 * kMs));  // starts the first interval
  EXPECT_FALSE(timer.due(5'900 * kMs));
  EXPECT_TRUE(timer.due(6'000 * kMs));
  EXPECT_FALSE(timer.due(6'500 * kMs));
  EXPECT_TRUE(timer.due(7'200 * kMs));
  EXPECT_FALSE(timer.due(8'100 * kMs));  // from 7.2 s
  EXPECT_TRUE(timer.due(8'200 * kMs));
}

TEST(StatsTimer, NoIntervalNoStats) {
  for (double interval : {0.0, -1.0}) {
    StatsTimer timer(interval);
    for (int i = 1; i < 100; ++i) EXPECT_FALSE(timer.due(static_cast<platform::TimeNs>(i) * 1000 * kMs));
  }
}

class Recorder : public EventSink {
 public:
  explicit Recorder(std::vector<std::string>& lines, bool fail) : lines_(lines), fail_(fail) {}
  void write(std::string_view line) override {
    lines_.emplace_back(line);
    if (fail_) count_failure("test");
  }
  void flush() override { ++flushes; }
  int flushes = 0;

 private:
  std::vector<std::string>& lines_;
  bool fail_;
};

TEST(EventEmitter, WritesEveryLineToEverySinkAndSumsFailures) {
  std::vector<std::string> a, b;
  std::vector<std::unique_ptr<EventSink>> sinks;
  sinks.push_back(std::make_unique<Recorder>(a, false));
  sinks.push_back(std::make_unique<Recorder>(b, true));
  EventEmitter events(sinks);
  events.write("one");
  events.write("two");
  EXPECT_EQ(a, (std::vector<std::string>{"one", "two"}));
  EXPECT_EQ(b, a);
  EXPECT_EQ(events.flush().failures, 2u);
  EXPECT_EQ(static_cast<Recorder&>(*sinks[0]).flushes, 1);
  EXPECT_EQ(static_cast<Recorder&>(*sinks[1]).flushes, 1);
}

TEST(MapWriter, WithoutAMapNothingIsWrittenOrFailed) {
  MapWriter map;
  EXPECT_FALSE(map.attached());
  EXPECT_FALSE(map.add_loop_closure(LoopClosureEvent{}));
  EXPECT_FALSE(map.finish());
  EXPECT_EQ(map.health().failed_writes, 0u);
}

// A disk that is full, as this process sees it: no file may grow past `bytes` (RLIMIT_FSIZE; a
// write that would fails with EFBIG instead of raising SIGXFSZ, which is ignored meanwhile). The
// destructor frees the disk again.
class FullDisk {
 public:
  explicit FullDisk(rlim_t bytes) {
    getrlimit(RLIMIT_FSIZE, &saved_);
    previous_ = std::signal(SIGXFSZ, SIG_IGN);
    rlimit limit = saved_;
    limit.rlim_cur = bytes;
    setrlimit(RLIMIT_FSIZE, &limit);
  }
  ~FullDisk() {
    setrlimit(RLIMIT_FSIZE, &saved_);
    std::signal(SIGXFSZ, previous_);
  }

 private:
  rlimit saved_{};
  void (*previous_)(int) = nullptr;
};

KeyframeRecord with_session(const StoredKeyframe& k, std::uint32_t session) {
  KeyframeRecord r = k.record();
  r.info.session = session;
  return r;
}

// A new map file with one session begun.
struct NewMap {
  explicit NewMap(const char* name) : dir(name) {
    auto opened = MapStore::open(dir.file("map.sqlite"));
    if (!opened) {
      ADD_FAILURE() << opened.message();
      return;
    }
    store.emplace(std::move(*opened));
    if (auto begun = store->begin_session(name); begun) {
      session = *begun;
    } else {
      ADD_FAILURE() << begun.message();
    }
  }
  testing::ScratchDir dir;
  std::optional<MapStore> store;
  std::uint32_t session = 0;
};

TEST(MapWriter, WhatAFullDiskRefusedWaitsAndIsWrittenInOrderWhenSpaceReturns) {
  NewMap fresh("map_writer_full");
  ASSERT_TRUE(fresh.store);
  MapStore* store = &*fresh.store;
  const std::uint32_t* session = &fresh.session;
  MapWriter map(MapWriter::Options{.backlog_bytes = 64u << 20, .first_retry_s = 0});
  map.attach(*store);
  std::vector<StoredKeyframe> keyframes;
  for (std::uint64_t id = 0; id < 12; ++id) keyframes.push_back(synthetic_keyframe(id, *session, id));
  for (std::uint64_t id = 0; id < 3; ++id) EXPECT_FALSE(map.add_keyframe(with_session(keyframes[id], *session)));
  {
    FullDisk full(0);  // no file may grow
    auto failing = map.add_keyframe(with_session(keyframes[3], *session));
    ASSERT_TRUE(failing) << "the first refused write is reported";
    EXPECT_EQ(failing->state, "failing");
    EXPECT_EQ(failing->pending, 1u);
    EXPECT_FALSE(failing->message.empty());
    for (std::uint64_t id = 4; id < 8; ++id) EXPECT_FALSE(map.add_keyframe(with_session(keyframes[id], *session)));
    LoopClosureEvent closure;
    closure.query = {7, 0, 14.0, *session};
    closure.match = {1, 0, 2.0, *session};
    EXPECT_FALSE(map.add_loop_closure(closure));
    EXPECT_EQ(map.health().pending, 6u);
    EXPECT_EQ(map.health().lost, 0u);
  }
  // Space again: the next write takes the backlog with it, in order.
  auto recovered = map.add_keyframe(with_session(keyframes[8], *session));
  ASSERT_TRUE(recovered);
  EXPECT_EQ(recovered->state, "recovered");
  EXPECT_EQ(recovered->written_late, 6u);
  EXPECT_EQ(recovered->pending, 0u);
  const auto done = map.finish();
  ASSERT_TRUE(done);
  EXPECT_EQ(done->lost, 0u);
  KeyframeDatabase database(static_cast<int>(keyframes[0].codes.size()));
  auto loaded = store->load_keyframes(database, {});
  ASSERT_TRUE(loaded) << loaded.message();
  ASSERT_EQ(database.size(), 9u);
  for (std::size_t row = 0; row < 9; ++row) EXPECT_EQ(database.info(row).id, row);
  auto closures = store->loop_closures(*session);
  ASSERT_TRUE(closures);
  EXPECT_EQ(closures->size(), 1u);
  auto integrity = store->integrity_check();
  ASSERT_TRUE(integrity);
  EXPECT_EQ(*integrity, "ok");
}

TEST(MapWriter, AFullBacklogDropsTheOldestAndTheEndOfTheRunLosesWhatStillWaits) {
  NewMap fresh("map_writer_overflow");
  ASSERT_TRUE(fresh.store);
  MapStore* store = &*fresh.store;
  const std::uint32_t* session = &fresh.session;
  const StoredKeyframe first = synthetic_keyframe(0, *session, 0);
  const std::size_t one = first.codes.size() + first.branch.size() * sizeof(float) + first.thumbnail.size();
  MapWriter map(MapWriter::Options{.backlog_bytes = 3 * one + 3 * sizeof(StoredKeyframe), .first_retry_s = 0});
  map.attach(*store);
  EXPECT_FALSE(map.add_keyframe(with_session(first, *session)));
  FullDisk full(0);
  std::optional<WriterHealth> losing;
  for (std::uint64_t id = 1; id <= 6; ++id) {
    if (auto h = map.add_keyframe(with_session(synthetic_keyframe(id, *session, id), *session)); h && h->state == "losing")
      losing = h;
  }
  ASSERT_TRUE(losing) << "the first dropped item is reported";
  EXPECT_GT(losing->lost, 0u);
  const auto final_state = map.finish();
  ASSERT_TRUE(final_state);
  EXPECT_EQ(final_state->state, "final");
  EXPECT_EQ(final_state->lost, 6u) << "dropped, and what still waited at the end";
  EXPECT_EQ(final_state->pending, 0u);
}

TEST(MapWriter, AnItemTheMapRefusesForItselfIsDroppedAndCountedNotLeftToBlockTheRest) {
  NewMap fresh("map_writer_poison");
  ASSERT_TRUE(fresh.store);
  MapWriter map(MapWriter::Options{.backlog_bytes = 64u << 20, .first_retry_s = 0});
  map.attach(*fresh.store);
  const StoredKeyframe first = synthetic_keyframe(1, fresh.session, 0);
  EXPECT_FALSE(map.add_keyframe(with_session(first, fresh.session)));
  const auto refused = map.add_keyframe(with_session(first, fresh.session));  // a duplicate (session, id)
  ASSERT_TRUE(refused);
  EXPECT_EQ(refused->state, "refused");
  EXPECT_EQ(refused->lost, 1u);
  EXPECT_EQ(refused->pending, 0u) << "nothing waits for a retry that cannot help";
  for (std::uint64_t id = 1; id < 4; ++id)
    map.add_keyframe(with_session(synthetic_keyframe(1, fresh.session, id), fresh.session));
  const WriterHealth health = map.health();
  EXPECT_EQ(health.lost, 1u) << "the duplicate";
  EXPECT_EQ(health.pending, 0u);
  KeyframeDatabase database(static_cast<int>(first.codes.size()));
  ASSERT_TRUE(fresh.store->load_keyframes(database, {}));
  EXPECT_EQ(database.size(), 4u) << "keyframes 0-3, each once";
}

std::string read_all(const std::string& path) {
  std::ifstream in(path);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

TEST(EventsFile, LinesAFullDiskRefusedAreWrittenInOrderAndAHalfWrittenLineIsFinishedFirst) {
  testing::ScratchDir dir("events_full");
  const std::string path = dir.file("events.jsonl");
  auto sink = open_file_sink(path);
  ASSERT_TRUE(sink) << sink.message();
  (*sink)->write(R"({"n":1})");
  {
    // Room for 5 more bytes: the next line is written in part, the rest waits with the lines after it.
    FullDisk full(std::filesystem::file_size(path) + 5);
    (*sink)->write(R"({"n":2,"pad":"xxxxxxxx"})");
    (*sink)->write(R"({"n":3})");
    EXPECT_EQ((*sink)->pending(), 2u);
    EXPECT_GT((*sink)->failures(), 0u);
  }
  (*sink)->write(R"({"n":4})");
  EXPECT_EQ((*sink)->pending(), 0u);
  EXPECT_EQ((*sink)->written_late(), 2u);
  EXPECT_EQ((*sink)->lost(), 0u);
  EXPECT_EQ(read_all(path), "{\"n\":1}\n{\"n\":2,\"pad\":\"xxxxxxxx\"}\n{\"n\":3}\n{\"n\":4}\n");
}

TEST(EventsFile, AFullBacklogDropsWholeLinesOnlyAndCountsThem) {
  testing::ScratchDir dir("events_overflow");
  const std::string path = dir.file("events.jsonl");
  auto sink = open_file_sink(path, /*backlog_bytes=*/40);
  ASSERT_TRUE(sink) << sink.message();
  {
    FullDisk full(0);
    for (int n = 0; n < 10; ++n) (*sink)->write(fmt::format(R"({{"n":{}}})", n));
    EXPECT_GT((*sink)->lost(), 0u);
    EXPECT_LE((*sink)->pending() * 8, 40u + 8);
  }
  (*sink)->flush();
  EXPECT_EQ((*sink)->pending(), 0u);
  // What reached the file: whole lines, in order, the newest ones.
  const std::string text = read_all(path);
  EXPECT_EQ((*sink)->lost() + static_cast<std::uint64_t>(std::count(text.begin(), text.end(), '\n')), 10u);
  EXPECT_TRUE(text.ends_with("{\"n\":9}\n")) << text;
  int previous = -1;
  for (std::size_t at = 0; at < text.size();) {
    const std::size_t end = text.find('\n', at);
    ASSERT_NE(end, std::string::npos);
    const int n = std::stoi(text.substr(at + 5, end - at - 6));
    EXPECT_GT(n, previous);
    previous = n;
    at = end + 1;
  }
}

}  // namespace
}  // namespace retrace::pipeline
