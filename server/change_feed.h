// A counter of changes that readers can wait on: the positioning path bumps
// it at every ack, session opened or ended; the live map's event streams
// wait for it instead of polling. A bump costs an atomic increment unless a
// reader is waiting.
#ifndef HEADWAY_SERVER_CHANGE_FEED_H_
#define HEADWAY_SERVER_CHANGE_FEED_H_

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <mutex>

namespace headway::server {

class ChangeFeed {
 public:
  void Bump() {
    count_.fetch_add(1);
    // seq_cst on both sides: either the waiter sees the new count before it
    // sleeps, or this sees the waiter and wakes it under the lock.
    if (waiters_.load() > 0) {
      std::lock_guard<std::mutex> lock(mu_);
      cv_.notify_all();
    }
  }
  uint64_t count() const { return count_.load(); }
  // Waits until the count differs from `seen` or `timeout` passes; the count.
  uint64_t WaitPast(uint64_t seen, std::chrono::milliseconds timeout) const {
    waiters_.fetch_add(1);
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait_for(lock, timeout, [&] { return count_.load() != seen; });
    }
    waiters_.fetch_sub(1);
    return count_.load();
  }

 private:
  std::atomic<uint64_t> count_{0};
  mutable std::atomic<int> waiters_{0};
  mutable std::mutex mu_;
  mutable std::condition_variable cv_;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_CHANGE_FEED_H_
