#include "server/service_stats.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/log.h"

namespace headway::server {

void ServiceStats::RecordBatch(double seconds, size_t samples, size_t updates) {
  constexpr size_t kMaxLatencies = 100000;  // enough for a p99, bounded memory
  std::lock_guard<std::mutex> lock(mu_);
  if (batch_ms_.size() < kMaxLatencies) batch_ms_.push_back(static_cast<float>(seconds * 1000));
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
