#include "core/eval/metrics.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "core/geometry.h"

namespace headway::eval {

double PercentileSorted(const std::vector<double>& sorted, double q) {
  const double pos = std::clamp(q, 0.0, 1.0) * static_cast<double>(sorted.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(pos));
  const size_t hi = std::min(lo + 1, sorted.size() - 1);
  return sorted[lo] + (pos - static_cast<double>(lo)) * (sorted[hi] - sorted[lo]);
}

ErrorStats ComputeErrorStats(std::vector<double> errors) {
  ErrorStats s;
  s.n = static_cast<int64_t>(errors.size());
  if (errors.empty()) return s;
  std::sort(errors.begin(), errors.end());
  double sum = 0, sum2 = 0;
  for (double e : errors) {
    sum += e;
    sum2 += e * e;
  }
  s.mean = sum / errors.size();
  s.rms = std::sqrt(sum2 / errors.size());
  s.p50 = PercentileSorted(errors, 0.50);
  s.p67 = PercentileSorted(errors, 0.67);
  s.p75 = PercentileSorted(errors, 0.75);
  s.p95 = PercentileSorted(errors, 0.95);
  s.max = errors.back();
  return s;
}

double WrappedRmse(const std::vector<double>& diffs_rad) {
  if (diffs_rad.empty()) return 0;
  double sum2 = 0;
  for (double d : diffs_rad) {
    const double w = WrapPi(d);
    sum2 += w * w;
  }
  return std::sqrt(sum2 / diffs_rad.size());
}

std::optional<Eigen::Vector2d> InterpolateTrack(const std::vector<TrackPoint>& track,
                                                int64_t t_ns) {
  if (track.empty() || t_ns < track.front().t_ns || t_ns > track.back().t_ns) return std::nullopt;
  auto hi = std::lower_bound(track.begin(), track.end(), t_ns,
                             [](const TrackPoint& p, int64_t t) { return p.t_ns < t; });
  if (hi->t_ns == t_ns || hi == track.begin()) return Eigen::Vector2d(hi->x_m, hi->y_m);
  const TrackPoint& b = *hi;
  const TrackPoint& a = *(hi - 1);
  const double w = static_cast<double>(t_ns - a.t_ns) / static_cast<double>(b.t_ns - a.t_ns);
  return Eigen::Vector2d(a.x_m + w * (b.x_m - a.x_m), a.y_m + w * (b.y_m - a.y_m));
}

std::vector<double> PositionErrorsAtTruth(const std::vector<TrackPoint>& track,
                                          const std::vector<TrackPoint>& truth) {
  std::vector<double> errors;
  for (const TrackPoint& t : truth) {
    if (auto p = InterpolateTrack(track, t.t_ns)) {
      errors.push_back((*p - Eigen::Vector2d(t.x_m, t.y_m)).norm());
    }
  }
  return errors;
}

double StepCountResult::accuracy() const {
  if (truth <= 0) return detected == 0 ? 1.0 : 0.0;
  return std::max(0.0, 1.0 - static_cast<double>(std::llabs(detected - truth)) / truth);
}

std::optional<Eigen::Quaterniond> InterpolateAttitude(const std::vector<int64_t>& times,
                                                      const std::vector<Eigen::Quaterniond>& q,
                                                      int64_t t_ns, int64_t max_gap_ns) {
  if (times.empty() || t_ns < times.front() || t_ns > times.back()) return std::nullopt;
  const size_t hi = std::lower_bound(times.begin(), times.end(), t_ns) - times.begin();
  if (times[hi] == t_ns) return q[hi];
  const size_t lo = hi - 1;
  if (times[hi] - times[lo] > max_gap_ns) return std::nullopt;
  const double w =
      static_cast<double>(t_ns - times[lo]) / static_cast<double>(times[hi] - times[lo]);
  return q[lo].slerp(w, q[hi]);
}

}  // namespace headway::eval
