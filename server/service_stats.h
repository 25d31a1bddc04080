// The figures behind the stats log line: batches, samples, updates and the
// batch latency since the last line.
#ifndef HEADWAY_SERVER_SERVICE_STATS_H_
#define HEADWAY_SERVER_SERVICE_STATS_H_

#include <cstddef>
#include <cstdint>
#include <mutex>
#include <string>
#include <vector>

namespace headway::server {

class ServiceStats {
 public:
  void RecordBatch(double seconds, size_t samples, size_t updates);
  // Logs one "stats" line for the `interval_s` since the last one and
  // starts a new interval.
  void LogAndReset(double interval_s, size_t sessions, size_t streaming, size_t queue);

 private:
  std::mutex mu_;
  std::vector<float> batch_ms_;  // at most kMaxLatencies per interval
  int64_t batches_ = 0, samples_ = 0, updates_ = 0;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_SERVICE_STATS_H_
