#include "platform/bounded_queue.h"

#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace retrace::platform {
namespace {

TEST(BoundedQueue, DropOldestKeepsNewestAndCountsDrops) {
  BoundedQueue<int> queue(3, QueuePolicy::kDropOldest);
  for (int i = 0; i < 7; ++i) ASSERT_TRUE(queue.push(i));
  EXPECT_EQ(queue.dropped(), 4u);
  EXPECT_EQ(queue.size(), 3u);
  EXPECT_EQ(queue.try_pop(), 4);
  EXPECT_EQ(queue.try_pop(), 5);
  EXPECT_EQ(queue.try_pop(), 6);
  EXPECT_EQ(queue.try_pop(), std::nullopt);
}

TEST(BoundedQueue, BlockPolicyLosesNothingUnderAFastProducer) {
  BoundedQueue<int> queue(2, QueuePolicy::kBlock);
  constexpr int kItems = 5000;
  std::thread producer([&] {
    for (int i = 0; i < kItems; ++i) ASSERT_TRUE(queue.push(i));
    queue.close();
  });
  std::vector<int> received;
  while (auto item = queue.pop()) received.push_back(*item);
  producer.join();
  ASSERT_EQ(received.size(), static_cast<std::size_t>(kItems));
  for (int i = 0; i < kItems; ++i) ASSERT_EQ(received[i], i);
  EXPECT_EQ(queue.dropped(), 0u);
  EXPECT_LE(queue.high_water(), 2u);
}

TEST(BoundedQueue, CloseDrainsRemainingItemsThenEnds) {
  BoundedQueue<int> queue(4, QueuePolicy::kBlock);
  queue.push(1);
  queue.push(2);
  queue.close();
  EXPECT_FALSE(queue.push(3));
  EXPECT_EQ(queue.pop(), 1);
  EXPECT_EQ(queue.pop(), 2);
  EXPECT_EQ(queue.pop(), std::nullopt);
  EXPECT_TRUE(queue.closed_and_empty());
}

TEST(BoundedQueue, CloseWakesABlockedProducer) {
  BoundedQueue<int> queue(1, QueuePolicy::kBlock);
  ASSERT_TRUE(queue.push(1));
  std::atomic<bool> returned{false};
  std::atomic<bool> accepted{true};
  std::thread producer([&] {
    accepted = queue.push(2);  // blocks: the queue is full
    returned = true;
  });
  // close() must come while the producer waits in push(), not before it got there: wait until the
  // queue counts it as blocked (bounded, so a push that never blocks fails here instead of hanging).
  for (int i = 0; i < 10'000 && queue.blocked_producers() == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  EXPECT_EQ(queue.blocked_producers(), 1U) << "the producer never blocked on the full queue";
  EXPECT_FALSE(returned) << "push() into a full kBlock queue returned before close()";
  queue.close();
  producer.join();
  EXPECT_TRUE(returned);
  EXPECT_FALSE(accepted);  // a closed queue takes nothing
  EXPECT_EQ(queue.blocked_producers(), 0U);
  EXPECT_EQ(queue.size(), 1U);
  EXPECT_EQ(queue.pop(), 1);  // what was queued before close() still drains
  EXPECT_EQ(queue.pop(), std::nullopt);
}

TEST(BoundedQueue, PopForTimesOutOnAnEmptyOpenQueue) {
  BoundedQueue<int> queue(1, QueuePolicy::kDropOldest);
  EXPECT_EQ(queue.pop_for(std::chrono::milliseconds(5)), std::nullopt);
  EXPECT_FALSE(queue.closed_and_empty());
}

}  // namespace
}  // namespace retrace::platform
