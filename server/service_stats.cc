#include "server/service_stats.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/log.h"

namespace headway::server {

void LatencyHistogram::Record(double seconds) {
  size_t b = 0;
  while (b + 1 < kBuckets && !(seconds <= kBoundsS[b])) ++b;
  ++counts_[b];
  sum_us_ += static_cast<uint64_t>(std::max(0.0, seconds) * 1e6);
}

uint64_t LatencyHistogram::count() const {
  uint64_t n = 0;
  for (const auto& c : counts_) n += c.load();
  return n;
}

void LatencyHistogram::AppendTo(const std::string& name, const std::string& help,
                                std::string* out) const {
  absl::StrAppend(out, "# HELP ", name, " ", help, "\n# TYPE ", name, " histogram\n");
  uint64_t cumulative = 0;
  for (size_t b = 0; b < kBuckets; ++b) {
    cumulative += counts_[b].load();
    absl::StrAppend(out, name, "_bucket{le=\"",
                    b + 1 < kBuckets ? absl::StrCat(kBoundsS[b]) : std::string("+Inf"), "\"} ",
                    cumulative, "\n");
  }
  absl::StrAppend(out, name, "_sum ", absl::StrFormat("%.6f", sum_us_.load() * 1e-6), "\n", name,
                  "_count ", cumulative, "\n");
}

void AppendMetric(const std::string& name, const char* type, const std::string& help, double value,
                  std::string* out) {
  absl::StrAppend(out, "# HELP ", name, " ", help, "\n# TYPE ", name, " ", type, "\n", name, " ",
                  value, "\n");
}

void ServiceStats::RecordBatch(double apply_s, double ack_s, size_t samples, size_t updates) {
  constexpr size_t kMaxLatencies = 100000;  // enough for a p99, bounded memory
  ++batches_total;
  samples_total += samples;
  steps_total += updates;
  batch_ack.Record(ack_s);
  std::lock_guard<std::mutex> lock(mu_);
  if (batch_ms_.size() < kMaxLatencies) batch_ms_.push_back(static_cast<float>(apply_s * 1000));
  ++batches_;
  samples_ += static_cast<int64_t>(samples);
  updates_ += static_cast<int64_t>(updates);
}

void ServiceStats::LogAndReset(double interval_s, size_t sessions, size_t streaming, size_t queue) {
  std::vector<float> ms;
  int64_t batches, samples, updates;
  {
    std::lock_guard<std::mutex> lock(mu_);
    ms.swap(batch_ms_);
    batches = batches_;
    samples = samples_;
    updates = updates_;
    batches_ = samples_ = updates_ = 0;
  }
  std::sort(ms.begin(), ms.end());
  auto pct = [&](double q) {
    return ms.empty() ? 0.0 : ms[std::min(ms.size() - 1, static_cast<size_t>(q * ms.size()))];
  };
  Log(LogLevel::kInfo, "stats",
      {{"sessions", absl::StrCat(sessions)},
       {"streaming", absl::StrCat(streaming)},
       {"batches_per_s", absl::StrFormat("%.1f", batches / interval_s)},
       {"samples_per_s", absl::StrFormat("%.0f", samples / interval_s)},
       {"updates_per_s", absl::StrFormat("%.1f", updates / interval_s)},
       {"queue", absl::StrCat(queue)},
       {"batch_ms_p50", absl::StrFormat("%.2f", pct(0.5))},
       {"batch_ms_p99", absl::StrFormat("%.2f", pct(0.99))}});
}

}  // namespace headway::server
