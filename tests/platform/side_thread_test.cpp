#include "platform/side_thread.h"

#include <atomic>
#include <stdexcept>
#include <thread>

#include <gtest/gtest.h>

namespace retrace::platform {
namespace {

TEST(SideThread, RunsEachTaskOnOneOtherThreadAndWaitSeesItsEffects) {
  std::thread::id started_on;
  SideThread side([&] { started_on = std::this_thread::get_id(); });
  std::thread::id ran_on;
  long sum = 0;
  for (int i = 1; i <= 1000; ++i) {
    auto task = [&, i] {
      ran_on = std::this_thread::get_id();
      sum += i;  // unsynchronised on purpose: wait() must order it before the read below
    };
    side.start(task);
    side.wait();
    ASSERT_EQ(sum, static_cast<long>(i) * (i + 1) / 2);
    ASSERT_NE(ran_on, std::this_thread::get_id());
    ASSERT_EQ(ran_on, started_on) << "a task ran on a thread other than the one that started";
  }
}

TEST(SideThread, TheOwnerWorksWhileTheTaskRuns) {
  SideThread side;
  std::atomic<bool> owner_reached{false};
  bool task_saw_owner = false;
  auto task = [&] {
    while (!owner_reached.load()) std::this_thread::yield();
    task_saw_owner = true;
  };
  side.start(task);
  owner_reached = true;  // would deadlock if start() ran the task on this thread
  side.wait();
  EXPECT_TRUE(task_saw_owner);
}

TEST(SideThread, WaitWithNothingStartedReturnsAndAnExceptionReachesTheOwner) {
  SideThread side;
  side.wait();
  auto failing = [] { throw std::runtime_error("block matching failed"); };
  side.start(failing);
  EXPECT_THROW(side.wait(), std::runtime_error);
  int runs = 0;
  auto next = [&] { ++runs; };
  side.start(next);
  side.wait();
  EXPECT_EQ(runs, 1) << "the thread must go on after a task threw";
}

TEST(SideThread, DestroyedWhileIdleOrRightAfterATaskJoinsCleanly) {
  for (int i = 0; i < 50; ++i) {
    int runs = 0;
    {
      SideThread side;
      auto task = [&] { ++runs; };
      side.start(task);
      side.wait();
    }
    ASSERT_EQ(runs, 1);
    SideThread idle;
  }
}

}  // namespace
}  // namespace retrace::platform
