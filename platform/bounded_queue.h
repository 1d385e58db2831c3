// BoundedQueue<T>: the link between two pipeline stages. Its capacity is fixed and what happens when
// it is full is a named policy, because the two users need opposite things:
//   - kBlock: the producer waits (replay as fast as possible: nothing is lost, results reproducible);
//   - kDropOldest: the oldest item is discarded and counted (live cameras: stay current).
// close() marks the end of the stream: pop() drains what is left, then returns std::nullopt.
//
// Thread-safety: every member may be called from any thread; one mutex guards the deque and counters.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <mutex>
#include <optional>
#include <string_view>

namespace retrace::platform {

enum class QueuePolicy { kBlock, kDropOldest };

constexpr std::string_view to_string(QueuePolicy policy) {
  return policy == QueuePolicy::kBlock ? "block" : "drop-oldest";
}

template <typename T>
class BoundedQueue {
 public:
  BoundedQueue(std::size_t capacity, QueuePolicy policy) : capacity_(capacity), policy_(policy) {}

  // Returns false only if the queue is closed (the item is not taken).
  bool push(T item) {
    std::unique_lock lock(mutex_);
    if (policy_ == QueuePolicy::kBlock && !closed_ && items_.size() >= capacity_) {
      ++blocked_producers_;
      not_full_.wait(lock, [&] { return closed_ || items_.size() < capacity_; });
      --blocked_producers_;
    }
    if (closed_) return false;
    if (items_.size() >= capacity_) {
      items_.pop_front();
      ++dropped_;
    }
    items_.push_back(std::move(item));
    high_water_ = std::max(high_water_, items_.size());
    not_empty_.notify_one();
    return true;
  }

  // Waits for an item; std::nullopt once the queue is closed and empty.
  std::optional<T> pop() {
    std::unique_lock lock(mutex_);
    not_empty_.wait(lock, [&] { return closed_ || !items_.empty(); });
    return take_front(lock);
  }

  // Like pop() but gives up after `timeout`; std::nullopt on timeout or end of stream.
  template <typename Rep, typename Period>
  std::optional<T> pop_for(std::chrono::duration<Rep, Period> timeout) {
    std::unique_lock lock(mutex_);
    not_empty_.wait_for(lock, timeout, [&] { return closed_ || !items_.empty(); });
    return take_front(lock);
  }

  std::optional<T> try_pop() {
    std::unique_lock lock(mutex_);
    return take_front(lock);
  }

  void close() {
    std::lock_guard lock(mutex_);
    closed_ = true;
    not_empty_.notify_all();
    not_full_.notify_all();
  }

  bool closed_and_empty() const {
    std::lock_guard lock(mutex_);
    return closed_ && items_.empty();
  }
  std::size_t size() const {
    std::lock_guard lock(mutex_);
    return items_.size();
  }
  std::uint64_t dropped() const {
    std::lock_guard lock(mutex_);
    return dropped_;
  }
  std::size_t high_water() const {
    std::lock_guard lock(mutex_);
    return high_water_;
  }
  // Producers waiting in push() for a free place (kBlock) right now.
  std::size_t blocked_producers() const {
    std::lock_guard lock(mutex_);
    return blocked_producers_;
  }
  std::size_t capacity() const { return capacity_; }
  QueuePolicy policy() const { return policy_; }

 private:
  std::optional<T> take_front(std::unique_lock<std::mutex>&) {
    if (items_.empty()) return std::nullopt;
    std::optional<T> item(std::move(items_.front()));
    items_.pop_front();
    not_full_.notify_one();
    return item;
  }

  const std::size_t capacity_;
  const QueuePolicy policy_;
  mutable std::mutex mutex_;
  std::condition_variable not_empty_;
  std::condition_variable not_full_;
  std::deque<T> items_;        // guarded by mutex_
  bool closed_ = false;        // guarded by mutex_
  std::uint64_t dropped_ = 0;  // guarded by mutex_
  std::size_t high_water_ = 0; // guarded by mutex_
  std::size_t blocked_producers_ = 0;  // guarded by mutex_
};

}  // namespace retrace::platform
