// The live Track streams, so that a takeover, a stream that never sends and
// a client that never reads can be cut off.
#ifndef HEADWAY_SERVER_STREAM_TABLE_H_
#define HEADWAY_SERVER_STREAM_TABLE_H_

#include <chrono>
#include <cstdint>
#include <map>
#include <mutex>
#include <vector>

#include "grpcpp/grpcpp.h"

namespace headway::server {

class StreamTable {
 public:
  // Registers a stream; its id is never 0 and never reused.
  uint64_t Add(grpc::CallbackServerContext* context) {
    std::lock_guard<std::recursive_mutex> lock(mu_);
    streams_[next_] = {context, Clock::now()};
    return next_++;
  }
  // Must run before the stream's context is gone (its OnDone).
  void Remove(uint64_t id) {
    std::lock_guard<std::recursive_mutex> lock(mu_);
    streams_.erase(id);
  }
  // A message arrived on the stream.
  void Touch(uint64_t id) {
    std::lock_guard<std::recursive_mutex> lock(mu_);
    if (auto it = streams_.find(id); it != streams_.end()) it->second.last = Clock::now();
  }
  void Cancel(uint64_t id) {
    // Recursive: should gRPC run a reaction (and Remove) inside TryCancel.
    std::lock_guard<std::recursive_mutex> lock(mu_);
    if (auto it = streams_.find(id); it != streams_.end()) it->second.context->TryCancel();
  }
  // Cancels the streams with no message for longer than `timeout_s`;
  // returns how many.
  int CancelSilent(double timeout_s) {
    std::lock_guard<std::recursive_mutex> lock(mu_);
    const auto now = Clock::now();
    std::vector<uint64_t> silent;
    for (const auto& [id, s] : streams_)
      if (std::chrono::duration<double>(now - s.last).count() > timeout_s) silent.push_back(id);
    for (uint64_t id : silent) Cancel(id);
    return static_cast<int>(silent.size());
  }
  size_t size() {
    std::lock_guard<std::recursive_mutex> lock(mu_);
    return streams_.size();
  }

 private:
  using Clock = std::chrono::steady_clock;
  struct Stream {
    grpc::CallbackServerContext* context;
    Clock::time_point last;
  };
  std::recursive_mutex mu_;
  std::map<uint64_t, Stream> streams_;
  uint64_t next_ = 1;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_STREAM_TABLE_H_
