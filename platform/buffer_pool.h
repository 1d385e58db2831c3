// BufferPool: a fixed set of equally sized byte buffers allocated once, so that the frame path
// allocates nothing in steady state. acquire() lends a buffer as a PooledBuffer, which returns it to
// the pool when destroyed; when all buffers are lent, acquire() returns an empty PooledBuffer and the
// caller decides (a live camera drops the frame and counts it).
//
// Thread-safety: acquire() and the return of a buffer may happen on any thread (one mutex guards the
// free list). The pool must outlive every buffer it lent; this is asserted at destruction.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <span>
#include <vector>

namespace retrace::platform {

class BufferPool;

class PooledBuffer {
 public:
  PooledBuffer() = default;
  PooledBuffer(PooledBuffer&& other) noexcept { *this = std::move(other); }
  PooledBuffer& operator=(PooledBuffer&& other) noexcept;
  PooledBuffer(const PooledBuffer&) = delete;
  PooledBuffer& operator=(const PooledBuffer&) = delete;
  ~PooledBuffer() { release(); }

  explicit operator bool() const { return pool_ != nullptr; }
  std::uint8_t* data() { return data_; }
  const std::uint8_t* data() const { return data_; }
  std::size_t size() const { return size_; }
  std::span<std::uint8_t> bytes() { return {data_, size_}; }
  std::span<const std::uint8_t> bytes() const { return {data_, size_}; }

  // Returns the buffer to its pool early; the PooledBuffer becomes empty.
  void release();

 private:
  friend class BufferPool;
  PooledBuffer(BufferPool* pool, std::size_t index, std::uint8_t* data, std::size_t size)
      : pool_(pool), index_(index), data_(data), size_(size) {}

  BufferPool* pool_ = nullptr;
  std::size_t index_ = 0;
  std::uint8_t* data_ = nullptr;
  std::size_t size_ = 0;
};

class BufferPool {
 public:
  BufferPool(std::size_t count, std::size_t buffer_size);
  BufferPool(const BufferPool&) = delete;
  BufferPool& operator=(const BufferPool&) = delete;
  ~BufferPool();

  // A free buffer, or an empty PooledBuffer when every buffer is lent out.
  PooledBuffer acquire();

  std::size_t buffer_size() const { return buffer_size_; }
  std::size_t count() const { return count_; }
  std::size_t available() const;
  // How many times acquire() found the pool empty.
  std::uint64_t exhausted() const;

 private:
  friend class PooledBuffer;
  void give_back(std::size_t index);

  const std::size_t count_;
  const std::size_t buffer_size_;
  std::unique_ptr<std::uint8_t[]> storage_;
  mutable std::mutex mutex_;
  std::vector<std::size_t> free_;  // guarded by mutex_; reserved to count_, so never reallocates
  std::uint64_t exhausted_ = 0;    // guarded by mutex_
};

}  // namespace retrace::platform
