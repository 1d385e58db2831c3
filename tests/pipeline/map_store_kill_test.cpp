// The map store's crash contract: a writer process killed with SIGKILL at a random moment loses no
// acknowledged keyframe, leaves no half-written transaction and no corruption.
//
// A forked child opens the map, begins a session and writes keyframes in a loop, one per commit or
// in batches, writing "K <id>" to a pipe after each acknowledgement. The parent kills it at a seeded
// random moment (from during open() to deep into the loop), reopens the map and checks every
// acknowledged keyframe byte for byte against what its (seed, session, id) says was written.
//
// What this cannot show: a power cut. SIGKILL leaves the kernel's page cache to reach the disk, so
// it tests SQLite's atomic commit and WAL recovery, not the fsync (synchronous=FULL) behind it.
#include <csignal>
#include <cstdio>
#include <sstream>
#include <string>
#include <thread>

#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include "pipeline/map_store.h"
#include "tests/pipeline/map_store_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

using map_test::synthetic_keyframe;

void say(int fd, const std::string& line) {
  const std::string text = line + "\n";
  // One write(2) per line: it lands in the pipe whole, before the next keyframe starts.
  if (::write(fd, text.data(), text.size()) != static_cast<ssize_t>(text.size())) ::_exit(3);
}

// The child: never returns.
[[noreturn]] void write_until_killed(const std::string& path, std::uint64_t seed, int round, int batch, int fd) {
  auto store = MapStore::open(path);
  if (!store) {
    say(fd, "E " + store.message());
    ::_exit(1);
  }
  auto session = store->begin_session("kill round " + std::to_string(round));
  if (!session) {
    say(fd, "E " + session.message());
    ::_exit(1);
  }
  say(fd, "S " + std::to_string(*session));
  for (std::uint64_t id = 0; id < 1'000'000; id += static_cast<std::uint64_t>(batch)) {
    std::optional<MapBatch> transaction;
    if (batch > 1) {
      auto b = store->begin_batch();
      if (!b) {
        say(fd, "E " + b.message());
        ::_exit(1);
      }
      transaction.emplace(std::move(*b));
    }
    for (std::uint64_t k = id; k < id + static_cast<std::uint64_t>(batch); ++k) {
      if (auto s = store->add_keyframe(synthetic_keyframe(seed, *session, k).record()); !s) {
        say(fd, "E " + s.message());
        ::_exit(1);
      }
    }
    if (transaction) {
      if (auto s = transaction->commit(); !s) {
        say(fd, "E " + s.message());
        ::_exit(1);
      }
    }
    for (std::uint64_t k = id; k < id + static_cast<std::uint64_t>(batch); ++k) say(fd, "K " + std::to_string(k));
  }
  ::_exit(0);
}

struct ChildReport {
  std::optional<std::uint32_t> session;
  std::uint64_t acknowledged = 0;  // ids 0..acknowledged-1
  std::string error;
};

ChildReport read_report(int fd) {
  std::string text;
  char buffer[4096];
  ssize_t n = 0;
  while ((n = ::read(fd, buffer, sizeof buffer)) > 0) text.append(buffer, static_cast<std::size_t>(n));
  ChildReport report;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.rfind("S ", 0) == 0) report.session = static_cast<std::uint32_t>(std::stoul(line.substr(2)));
    if (line.rfind("E ", 0) == 0) report.error = line.substr(2);
    if (line.rfind("K ", 0) == 0) {
      const std::uint64_t id = std::stoull(line.substr(2));
      EXPECT_EQ(id, report.acknowledged) << "acknowledgements out of order";
      report.acknowledged = id + 1;
    }
  }
  return report;
}

TEST(MapStoreKill, SigkillAtRandomMomentsLosesNothingAcknowledged) {
  const std::uint64_t seed = testing::test_seed(61);
  std::mt19937_64 rng(seed);
  testing::ScratchDir dir("map_kill");
  const std::string path = dir.file("map.db");
  std::uint32_t highest_session = 0;
  std::uint64_t total_acknowledged = 0;
  int committed_unacknowledged = 0;
  constexpr int kRounds = 10;
  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    // Every third round writes batches of 4, so kills land inside multi-keyframe transactions.
    const int batch = round % 3 == 2 ? 4 : 1;
    // Up to 400 ms; one round in five within the first 3 ms, i.e. while open() creates or recovers.
    const auto delay_us = round % 5 == 0 ? std::uniform_int_distribution<int>(0, 3'000)(rng)
                                         : std::uniform_int_distribution<int>(5'000, 400'000)(rng);
    int fds[2];
    ASSERT_EQ(::pipe(fds), 0);
    const pid_t child = ::fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
      ::close(fds[0]);
      write_until_killed(path, seed, round, batch, fds[1]);
    }
    ::close(fds[1]);
    std::this_thread::sleep_for(std::chrono::microseconds(delay_us));
    ASSERT_EQ(::kill(child, SIGKILL), 0);
    int status = 0;
    ASSERT_EQ(::waitpid(child, &status, 0), child);
    const ChildReport report = read_report(fds[0]);
    ::close(fds[0]);
    ASSERT_TRUE(report.error.empty()) << "the writer failed: " << report.error;
    ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << "the writer ended before the kill";
    std::printf("[ round %d ] killed after %d us, batch %d, session %s, %llu acknowledged\n", round, delay_us, batch,
                report.session ? std::to_string(*report.session).c_str() : "-",
                static_cast<unsigned long long>(report.acknowledged));

    auto store = MapStore::open(path);
    ASSERT_TRUE(store) << store.message();
    auto check = store->integrity_check();
    ASSERT_TRUE(check) << check.message();
    EXPECT_EQ(*check, "ok");
    auto sessions = store->sessions();
    ASSERT_TRUE(sessions) << sessions.message();
    if (!report.session) continue;  // killed before its session was acknowledged
    const std::uint32_t session = *report.session;
    EXPECT_GT(session, highest_session) << "a new session id must be above every earlier one";
    highest_session = std::max(highest_session, session);
    std::uint64_t present = 0;
    for (const SessionInfo& s : *sessions) {
      if (s.id == session) present = s.keyframes;
    }
    // Everything acknowledged is there; beyond it at most the one transaction whose commit finished
    // before its acknowledgement was written, and then all of it (atomicity).
    EXPECT_GE(present, report.acknowledged);
    const std::uint64_t extra = present - std::min(present, report.acknowledged);
    EXPECT_TRUE(extra == 0 || extra == static_cast<std::uint64_t>(batch)) << extra << " unacknowledged keyframes";
    if (extra != 0) ++committed_unacknowledged;
    for (std::uint64_t id = 0; id < present; ++id) {
      auto k = store->read_keyframe(session, id);
      ASSERT_TRUE(k) << k.message();
      ASSERT_TRUE(k->has_value()) << "keyframe " << id << " of session " << session << " is missing";
      if (!map_test::expect_same(**k, synthetic_keyframe(seed, session, id))) break;
    }
    total_acknowledged += report.acknowledged;
  }
  // A kill during the commit's fsync finds its log frames already written to the page cache, so the
  // transaction survives unacknowledged: that is the common case, not a failure.
  std::printf("[ summary ] %llu keyframes acknowledged over %d kills; %d kills between a commit's log write and "
              "its acknowledgement\n",
              static_cast<unsigned long long>(total_acknowledged), kRounds, committed_unacknowledged);
  // The test means nothing if the writer never got a keyframe in.
  EXPECT_GT(total_acknowledged, 0u);

  // The map is still a map: it loads whole.
  auto store = MapStore::open(path);
  ASSERT_TRUE(store) << store.message();
  KeyframeDatabase database(4096);
  auto loaded = store->load_keyframes(database, {});
  ASSERT_TRUE(loaded) << loaded.message();
  EXPECT_GE(loaded->total, total_acknowledged);
}

}  // namespace
}  // namespace retrace::pipeline
