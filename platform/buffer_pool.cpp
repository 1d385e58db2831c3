#include "platform/buffer_pool.h"

#include <cassert>
#include <utility>

namespace retrace::platform {

PooledBuffer& PooledBuffer::operator=(PooledBuffer&& other) noexcept {
  if (this != &other) {
    release();
    pool_ = std::exchange(other.pool_, nullptr);
    index_ = other.index_;
    data_ = std::exchange(other.data_, nullptr);
    size_ = std::exchange(other.size_, 0);
  }
  return *this;
}

void PooledBuffer::release() {
  if (pool_ != nullptr) pool_->give_back(index_);
  pool_ = nullptr;
  data_ = nullptr;
  size_ = 0;
}

BufferPool::BufferPool(std::size_t count, std::size_t buffer_size)
    : count_(count), buffer_size_(buffer_size), storage_(new std::uint8_t[count * buffer_size]) {
  free_.reserve(count);
  // Hand out low indices first so a lightly used pool touches few pages.
  for (std::size_t i = count; i-- > 0;) free_.push_back(i);
}

BufferPool::~BufferPool() {
  assert(free_.size() == count_ && "a PooledBuffer outlived its BufferPool");
}

PooledBuffer BufferPool::acquire() {
  std::lock_guard lock(mutex_);
  if (free_.empty()) {
    ++exhausted_;
    return {};
  }
  const std::size_t index = free_.back();
  free_.pop_back();
  return PooledBuffer(this, index, storage_.get() + index * buffer_size_, buffer_size_);
}

void BufferPool::give_back(std::size_t index) {
  std::lock_guard lock(mutex_);
  free_.push_back(index);
}

std::size_t BufferPool::available() const {
  std::lock_guard lock(mutex_);
  return free_.size();
}

std::uint64_t BufferPool::exhausted() const {
  std::lock_guard lock(mutex_);
  return exhausted_;
}

}  // namespace retrace::platform
