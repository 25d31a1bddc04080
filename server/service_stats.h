// The figures behind the stats log line (batches, samples, updates and the
// batch latency since the last line) and behind /metrics (the same since
// start, as Prometheus counters and histograms).
#ifndef HEADWAY_SERVER_SERVICE_STATS_H_
#define HEADWAY_SERVER_SERVICE_STATS_H_

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <mutex>
#include <string>
#include <vector>

namespace headway::server {

// A Prometheus histogram of durations (cumulative buckets, sum, count);
// lock-free, so hot paths can record into it.
class LatencyHistogram {
 public:
  static constexpr double kBoundsS[] = {0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025,
                                        0.05,   0.1,   0.25,   0.5,   1,    2.5};
  static constexpr size_t kBuckets = sizeof(kBoundsS) / sizeof(double) + 1;  // + Inf

  void Record(double seconds);
  uint64_t count() const;
  // The "# HELP", "# TYPE" and the _bucket, _sum and _count lines.
  void AppendTo(const std::string& name, const std::string& help, std::string* out) const;

 private:
  std::atomic<uint64_t> counts_[kBuckets] = {};
  std::atomic<uint64_t> sum_us_{0};
};

// A counter or gauge in the Prometheus text format.
void AppendMetric(const std::string& name, const char* type, const std::string& help, double value,
                  std::string* out);

class ServiceStats {
 public:
  // `apply_s`: the positioning work; `ack_s`: from the batch's arrival to
  // its ack (the worker queue included).
  void RecordBatch(double apply_s, double ack_s, size_t samples, size_t updates);
  void RecordRecoveries(int64_t n) { recoveries_total += static_cast<uint64_t>(n); }
  // Logs one "stats" line for the `interval_s` since the last one and
  // starts a new interval.
  void LogAndReset(double interval_s, size_t sessions, size_t streaming, size_t queue);

  // Since start.
  std::atomic<uint64_t> batches_total{0}, samples_total{0}, steps_total{0};
  std::atomic<uint64_t> recoveries_total{0};
  // Beacon and pose messages checked on arrival that no longer applied when
  // their batch came (the session had moved to another level since).
  std::atomic<uint64_t> held_inputs_dropped_total{0};
  std::atomic<uint64_t> handed_over_total{0}, leases_lost_total{0}, resumed_from_store_total{0};
  LatencyHistogram batch_ack;

 private:
  std::mutex mu_;
  std::vector<float> batch_ms_;  // at most kMaxLatencies per interval
  int64_t batches_ = 0, samples_ = 0, updates_ = 0;
};

}  // namespace headway::server

#endif  // HEADWAY_SERVER_SERVICE_STATS_H_
