#include "tools/retrace/interference.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <fstream>
#include <string>
#include <thread>

#include <gtest/gtest.h>

namespace retrace::tools {
namespace {

// Running, not just present: a killed orphan stays a zombie where nothing reaps it (a container's
// first process may not).
bool alive(pid_t pid) {
  if (kill(pid, 0) != 0 && errno == ESRCH) return false;
  std::ifstream stat("/proc/" + std::to_string(pid) + "/stat");
  std::string line;
  std::getline(stat, line);
  const auto end_of_name = line.rfind(')');
  return end_of_name == std::string::npos || end_of_name + 2 >= line.size() || line[end_of_name + 2] != 'Z';
}

TEST(Interference, WorkersBusyTheCpuUntilStoppedAndAreReaped) {
  auto workers = Interference::start(2);
  ASSERT_TRUE(workers) << workers.message();
  ASSERT_EQ(workers->pids().size(), 2u);
  const auto pids = workers->pids();
  for (pid_t pid : pids) EXPECT_TRUE(alive(pid));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const double cpu_s = workers->stop();
  EXPECT_GT(cpu_s, 0.0) << "busy workers must have used CPU time";
  EXPECT_TRUE(workers->pids().empty());
  for (pid_t pid : pids) EXPECT_FALSE(alive(pid)) << pid << " was not reaped";
  EXPECT_EQ(workers->stop(), 0.0) << "stopping twice stops nothing";
}

TEST(Interference, NoneAndANegativeCount) {
  auto none = Interference::start(0);
  ASSERT_TRUE(none);
  EXPECT_TRUE(none->pids().empty());
  auto negative = Interference::start(-1);
  ASSERT_FALSE(negative);
  EXPECT_NE(negative.message().find("--interference -1"), std::string::npos) << negative.message();
}

// A benchmark killed mid-run must not leave workers spinning on the vehicle computer.
TEST(Interference, WorkersDieWithTheProcessThatStartedThem) {
  int pipe_fd[2];
  ASSERT_EQ(pipe(pipe_fd), 0);
  const pid_t bench = fork();
  ASSERT_GE(bench, 0);
  if (bench == 0) {
    close(pipe_fd[0]);
    auto workers = Interference::start(1);
    const pid_t worker = workers ? workers->pids().front() : -1;
    (void)!write(pipe_fd[1], &worker, sizeof worker);
    _exit(0);  // no destructor: only the death signal can stop the worker
  }
  close(pipe_fd[1]);
  pid_t worker = -1;
  ASSERT_EQ(read(pipe_fd[0], &worker, sizeof worker), static_cast<ssize_t>(sizeof worker));
  close(pipe_fd[0]);
  waitpid(bench, nullptr, 0);
  ASSERT_GT(worker, 0);
  // The orphaned worker is reaped by init (or a subreaper); poll for it to be gone.
  bool gone = false;
  for (int i = 0; i < 500 && !gone; ++i) {
    gone = !alive(worker);
    if (!gone) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  if (!gone) kill(worker, SIGKILL);
  EXPECT_TRUE(gone) << "worker " << worker << " outlived the process that started it";
}

}  // namespace
}  // namespace retrace::tools
