// Accuracy metrics shared by every suite of `headway bench-accuracy`.
#ifndef HEADWAY_CORE_EVAL_METRICS_H_
#define HEADWAY_CORE_EVAL_METRICS_H_

#include <cstdint>
#include <optional>
#include <vector>

#include "Eigen/Core"
#include "Eigen/Geometry"

namespace headway::eval {

// Distribution summary of non-negative errors (metres or degrees).
struct ErrorStats {
  int64_t n = 0;
  double mean = 0, p50 = 0, p67 = 0, p75 = 0, p95 = 0, max = 0;
  double rms = 0;
};
ErrorStats ComputeErrorStats(std::vector<double> errors);

// Percentile with linear interpolation between order statistics, q in [0, 1].
// `sorted` must be sorted ascending and non-empty.
double PercentileSorted(const std::vector<double>& sorted, double q);

// Root mean square of angle differences after wrapping each to (-pi, pi].
double WrappedRmse(const std::vector<double>& diffs_rad);

// A position estimate at a time (map frame).
struct TrackPoint {
  int64_t t_ns = 0;
  double x_m = 0, y_m = 0;
  double heading_rad = 0;
};

// Interpolates the estimate track linearly at time t; nullopt outside the
// track's time span (we never extrapolate, and never interpolate the truth).
std::optional<Eigen::Vector2d> InterpolateTrack(const std::vector<TrackPoint>& track, int64_t t_ns);

// Errors of `track` at each truth time inside the track's span.
std::vector<double> PositionErrorsAtTruth(const std::vector<TrackPoint>& track,
                                          const std::vector<TrackPoint>& truth);

// Step counting: accuracy = 1 - |detected - truth| / truth (can go below 0
// for gross overcounts; clamped at 0).
struct StepCountResult {
  int64_t detected = 0, truth = 0;
  double accuracy() const;
};

// Spherical interpolation between timestamped attitudes: nullopt when t is
// outside [first, last] or the bracketing samples are more than max_gap_ns
// apart. `times` ascending, same size as `q`.
std::optional<Eigen::Quaterniond> InterpolateAttitude(const std::vector<int64_t>& times,
                                                      const std::vector<Eigen::Quaterniond>& q,
                                                      int64_t t_ns, int64_t max_gap_ns);

}  // namespace headway::eval

#endif  // HEADWAY_CORE_EVAL_METRICS_H_
