#include "platform/buffer_pool.h"

#include <set>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace retrace::platform {
namespace {

TEST(BufferPool, ReusesTheSameBuffersInSteadyState) {
  BufferPool pool(3, 64);
  std::set<const std::uint8_t*> seen;
  for (int frame = 0; frame < 100; ++frame) {
    PooledBuffer a = pool.acquire();
    PooledBuffer b = pool.acquire();
    ASSERT_TRUE(a && b);
    seen.insert(a.data());
    seen.insert(b.data());
  }
  // Only the pool's own storage is ever handed out: no per-frame allocation.
  EXPECT_LE(seen.size(), 3u);
  EXPECT_EQ(pool.available(), 3u);
}

TEST(BufferPool, ExhaustionReturnsEmptyAndIsCounted) {
  BufferPool pool(2, 16);
  PooledBuffer a = pool.acquire();
  PooledBuffer b = pool.acquire();
  PooledBuffer c = pool.acquire();
  EXPECT_TRUE(a);
  EXPECT_TRUE(b);
  EXPECT_FALSE(c);
  EXPECT_EQ(pool.exhausted(), 1u);
  a.release();
  PooledBuffer d = pool.acquire();
  EXPECT_TRUE(d);
}

TEST(BufferPool, BuffersDoNotOverlap) {
  BufferPool pool(4, 32);
  std::vector<PooledBuffer> held;
  for (int i = 0; i < 4; ++i) {
    held.push_back(pool.acquire());
    std::fill(held.back().bytes().begin(), held.back().bytes().end(), static_cast<std::uint8_t>(i));
  }
  for (int i = 0; i < 4; ++i) {
    for (std::uint8_t byte : held[i].bytes()) ASSERT_EQ(byte, i);
  }
}

TEST(BufferPool, MovedBufferReturnsOnce) {
  BufferPool pool(1, 8);
  {
    PooledBuffer a = pool.acquire();
    PooledBuffer b = std::move(a);
    EXPECT_FALSE(a);  // NOLINT(bugprone-use-after-move): the moved-from state is the contract
    EXPECT_TRUE(b);
    EXPECT_EQ(pool.available(), 0u);
  }
  EXPECT_EQ(pool.available(), 1u);
}

TEST(BufferPool, ConcurrentAcquireAndReleaseKeepTheCount) {
  BufferPool pool(8, 128);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&] {
      for (int i = 0; i < 2000; ++i) {
        PooledBuffer buffer = pool.acquire();
        if (buffer) buffer.data()[0] = 1;
      }
    });
  }
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(pool.available(), 8u);
}

}  // namespace
}  // namespace retrace::platform
