#include "core/pedestrian/step_detector.h"

#include <algorithm>
#include <cmath>
#include <deque>

#include "core/geometry.h"

namespace headway {
namespace {

// The median of the recent step intervals (1 to kIntervals of them),
// without allocating: it runs at every acceleration peak.
double MedianInterval(const std::deque<double>& intervals) {
  double buf[StepDetector::kIntervals];
  size_t k = 0;
  for (const double v : intervals) {  // insertion sort: the same order as std::sort's
    size_t j = k++;
    for (; j > 0 && buf[j - 1] > v; --j) buf[j] = buf[j - 1];
    buf[j] = v;
  }
  return buf[k / 2];
}

}  // namespace

bool StepDetectorSettings::IsValid(std::string* error) const {
  if (!(lowpass_hz > 0.5 && lowpass_hz < 20)) {
    *error = "lowpass_hz must be in (0.5, 20)";
  } else if (!(mean_window_s > 0.2)) {
    *error = "mean_window_s must be > 0.2";
  } else if (!(min_step_interval_s > 0.1 && max_step_interval_s > min_step_interval_s)) {
    *error = "need 0.1 < min_step_interval_s < max_step_interval_s";
  } else if (!(min_peak_mps2 >= 0 && relative_threshold >= 0 && relative_threshold < 1)) {
    *error = "min_peak_mps2 >= 0 and relative_threshold in [0, 1) required";
  } else if (!(peak_decay_s > 0 && min_rise_mps2 >= 0)) {
    *error = "peak_decay_s > 0 and min_rise_mps2 >= 0 required";
  } else if (!(cadence_fraction >= 0 && cadence_fraction < 1)) {
    *error = "cadence_fraction must be in [0, 1)";
  } else if (!(cadence_max_interval_s > 0)) {
    *error = "cadence_max_interval_s must be > 0";
  } else {
    return true;
  }
  return false;
}

StepDetector::StepDetector(const StepDetectorSettings& settings) : s_(settings) {}

std::optional<DetectedStep> StepDetector::Update(const ImuSample& sample) {
  if (!sample.has_accel) return std::nullopt;
  const double a = sample.accel_mps2.norm();
  if (!started_) {
    started_ = true;
    lp_ = mean_ = a;
    last_t_ns_ = prev_t_ns_ = sample.t_ns;
    return std::nullopt;
  }
  const double dt = std::clamp(NsToS(sample.t_ns - last_t_ns_), 1e-4, 0.2);
  last_t_ns_ = sample.t_ns;
  // First-order low-pass and slow mean (exponential, time constants from Hz/s).
  lp_ += (1 - std::exp(-2 * kPi * s_.lowpass_hz * dt)) * (a - lp_);
  mean_ += (1 - std::exp(-dt / s_.mean_window_s)) * (lp_ - mean_);
  const double v = lp_ - mean_;
  amplitude_ *= std::exp(-dt / s_.peak_decay_s);
  sum_ += a;
  sum2_ += a * a;
  min_ = std::min(min_, a);
  max_ = std::max(max_, a);
  ++n_;

  std::optional<DetectedStep> step;
  // prev_ is a local maximum?
  if (prev_ > prev2_ && prev_ >= v) {
    const double threshold = std::max(s_.min_peak_mps2, s_.relative_threshold * amplitude_);
    const double since = last_step_ns_ == INT64_MIN ? 1e9 : NsToS(prev_t_ns_ - last_step_ns_);
    double min_interval = s_.min_step_interval_s;
    if (intervals_s_.size() >= 3) {
      min_interval = std::max(
          min_interval,
          s_.cadence_fraction * std::min(MedianInterval(intervals_s_), s_.cadence_max_interval_s));
    }
    if (prev_ > threshold && prev_ - valley_ > s_.min_rise_mps2 && since >= min_interval) {
      DetectedStep d;
      d.t_ns = prev_t_ns_;
      if (since <= s_.max_step_interval_s) {
        d.interval_s = since;
        intervals_s_.push_back(since);
        if (intervals_s_.size() > kIntervals) intervals_s_.pop_front();
      } else {
        intervals_s_.clear();  // a new walk
      }
      if (!intervals_s_.empty()) d.frequency_hz = 1.0 / MedianInterval(intervals_s_);
      const double mean = sum_ / n_;
      d.accel_variance = std::max(0.0, sum2_ / n_ - mean * mean);
      d.accel_range = max_ - min_;
      sum_ = sum2_ = 0;
      min_ = 1e9;
      max_ = -1e9;
      n_ = 0;
      last_step_ns_ = prev_t_ns_;
      amplitude_ = std::max(amplitude_, prev_);
      valley_ = prev_;
      ++steps_;
      step = d;
    }
  }
  valley_ = std::min(valley_, v);
  prev2_ = prev_;
  prev_ = v;
  prev_t_ns_ = sample.t_ns;
  return step;
}

}  // namespace headway

namespace headway {

template <typename Self, typename Archive>
void StepDetector::Serialize(Self& self, Archive& a) {
  a(self.last_t_ns_, self.started_, self.lp_, self.mean_, self.prev_, self.prev2_, self.prev_t_ns_,
    self.valley_, self.amplitude_, self.last_step_ns_, self.intervals_s_, self.sum_, self.sum2_,
    self.min_, self.max_, self.n_, self.steps_);
}

void StepDetector::SaveState(StateWriter* w) const { Serialize(*this, *w); }
void StepDetector::LoadState(StateReader* r) {
  Serialize(*this, *r);
  // More intervals than the detector keeps, or ones no step gave, are
  // damage (MedianInterval's buffer holds kIntervals).
  r->Require(intervals_s_.size() <= kIntervals &&
             std::all_of(intervals_s_.begin(), intervals_s_.end(),
                         [](double v) { return std::isfinite(v) && v >= 0; }));
}

}  // namespace headway
