#include "platform/realtime.h"

#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <string>
#include <thread>

#include <gtest/gtest.h>

namespace retrace::platform {
namespace {

bool contains(const std::string& text, std::string_view part) { return text.find(part) != std::string::npos; }

TEST(Realtime, OffByDefaultAndNothingToCheck) {
  const RealtimeOptions options;
  EXPECT_FALSE(options.any());
  EXPECT_TRUE(check_realtime(options, "realtime."));
  EXPECT_EQ(describe(options), "realtime: off");
}

TEST(Realtime, RefusesAThreadThatDoesNotExistACpuTheProcessMayNotUseAndAPriorityOutOfRange) {
  RealtimeOptions role;
  role.cpus["gpu"] = {0};
  auto refused = check_realtime(role, "realtime.");
  ASSERT_FALSE(refused);
  EXPECT_TRUE(contains(refused.message(), "realtime.cpus.gpu")) << refused.message();
  EXPECT_TRUE(contains(refused.message(), "encode")) << refused.message();

  RealtimeOptions cpu;
  cpu.cpus["encode"] = {0, 1000};
  refused = check_realtime(cpu, "realtime.");
  ASSERT_FALSE(refused);
  EXPECT_TRUE(contains(refused.message(), "realtime.cpus.encode: CPU 1000")) << refused.message();

  RealtimeOptions priority;
  priority.priority = 100;
  refused = check_realtime(priority, "realtime.");
  ASSERT_FALSE(refused);
  EXPECT_TRUE(contains(refused.message(), "1..99")) << refused.message();
}

TEST(Realtime, AThreadIsPinnedToItsRolesCpusAndOtherRolesAreLeftAlone) {
  RealtimeOptions options;
  options.cpus["encode"] = {0};
  ASSERT_TRUE(check_realtime(options, "realtime."));
  int cpu_count_encode = 0;
  int cpu_count_match = 0;
  bool on_cpu0 = false;
  std::thread([&] {
    ASSERT_TRUE(apply_to_this_thread(options, "encode"));
    cpu_set_t set;
    pthread_getaffinity_np(pthread_self(), sizeof set, &set);
    cpu_count_encode = CPU_COUNT(&set);
    on_cpu0 = CPU_ISSET(0, &set);
  }).join();
  std::thread([&] {
    ASSERT_TRUE(apply_to_this_thread(options, "match"));
    cpu_set_t set;
    pthread_getaffinity_np(pthread_self(), sizeof set, &set);
    cpu_count_match = CPU_COUNT(&set);
  }).join();
  EXPECT_EQ(cpu_count_encode, 1);
  EXPECT_TRUE(on_cpu0);
  cpu_set_t process;
  sched_getaffinity(0, sizeof process, &process);
  EXPECT_EQ(cpu_count_match, CPU_COUNT(&process)) << "an unconfigured role must keep the process's CPUs";
}

// Where the process may take SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit), a thread gets the
// configured priority; the refusal is tried below without those rights.
TEST(Realtime, APermittedPriorityIsTheThreadsSchedFifoPriority) {
  RealtimeOptions options;
  options.priority = 3;
  if (!check_realtime(options, "realtime.")) GTEST_SKIP() << "SCHED_FIFO is not permitted to this process";
  int policy = -1;
  sched_param param{};
  std::thread([&] {
    ASSERT_TRUE(apply_to_this_thread(options, "match"));
    pthread_getschedparam(pthread_self(), &policy, &param);
  }).join();
  EXPECT_EQ(policy, SCHED_FIFO);
  EXPECT_EQ(param.sched_priority, 3);
}

// In a child without the rights (an unprivileged user with a real-time priority limit of 0), a
// priority is refused with a message naming the key and what would permit it.
TEST(Realtime, APriorityTheProcessMayNotTakeIsRefusedNamingTheKeyAndTheLimit) {
  int pipe_fd[2];
  ASSERT_EQ(pipe(pipe_fd), 0);
  const pid_t child = fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    close(pipe_fd[0]);
    rlimit none{0, 0};
    setrlimit(RLIMIT_RTPRIO, &none);
    if (geteuid() == 0 && (setgid(65534) != 0 || setuid(65534) != 0)) _exit(2);  // drops every capability
    RealtimeOptions options;
    options.priority = 20;
    const auto refused = check_realtime(options, "realtime.");
    const std::string message = refused ? std::string("permitted") : refused.message();
    (void)!write(pipe_fd[1], message.data(), message.size());
    _exit(0);
  }
  close(pipe_fd[1]);
  std::string message;
  char buffer[512];
  for (ssize_t n; (n = read(pipe_fd[0], buffer, sizeof buffer)) > 0;) message.append(buffer, static_cast<std::size_t>(n));
  close(pipe_fd[0]);
  int status = 0;
  waitpid(child, &status, 0);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "the child could not drop its rights";
  EXPECT_TRUE(contains(message, "realtime.priority = 20: SCHED_FIFO was refused")) << message;
  EXPECT_TRUE(contains(message, "CAP_SYS_NICE")) << message;
  EXPECT_TRUE(contains(message, "(this process's: 0)")) << message;
}

}  // namespace
}  // namespace retrace::platform
