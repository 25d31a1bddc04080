// Streaming step detector on the accelerometer magnitude (orientation-free,
// so it works in every carrying mode). |a| is low-pass filtered, its slow
// mean removed, and a step is a peak that rises above an adaptive threshold
// (a fraction of the recent peak amplitude) and above the preceding valley,
// at least min_step_interval_s after the previous step. Paper section II.B
// step 3; step length model in step_length.h.
#ifndef HEADWAY_CORE_PEDESTRIAN_STEP_DETECTOR_H_
#define HEADWAY_CORE_PEDESTRIAN_STEP_DETECTOR_H_

#include <cstdint>
#include <deque>
#include <limits>
#include <optional>
#include <string>

#include "core/state_io.h"
#include "core/types.h"

namespace headway {

// Defaults tuned by `headway tune-steps` on the Oxford authors' tuning set
// (oxford-steps-optimisation/, 48 walks, 3 phones, 3 walkers); judged on
// their validation traces, which the search never saw (docs/heading.md).
struct StepDetectorSettings {
  double lowpass_hz = 3.0;            // |a| smoothing cut-off, Hz
  double mean_window_s = 1.0;         // slow mean removed from |a|, s
  double min_step_interval_s = 0.28;  // fastest cadence ~3.5 Hz, s
  double max_step_interval_s = 1.6;   // longer gaps end a walk, s
  double min_peak_mps2 = 0.5;         // absolute floor of the threshold, m/s^2
  double relative_threshold = 0.25;   // fraction of the recent peak amplitude
  double peak_decay_s = 3.0;          // forgetting time of the recent amplitude, s
  double min_rise_mps2 = 0.6;         // peak minus preceding valley, m/s^2
  // Once a cadence is established, a step must also come at least this
  // fraction of the median recent interval after the previous one (rejects
  // the second peak that pockets and swinging hands show within a step).
  double cadence_fraction = 0.6;  // dimensionless
  // ... of the median interval, but never of more than this: once a few
  // steps are missed the median is a stride, and a rule taking it at face
  // value keeps rejecting every other step (it locks in at half the cadence).
  double cadence_max_interval_s = std::numeric_limits<double>::infinity();  // s

  bool IsValid(std::string* error) const;
};

struct DetectedStep {
  int64_t t_ns = 0;           // time of the peak
  double frequency_hz = 0;    // from the recent step intervals; 0 for the first
  double accel_variance = 0;  // variance of |a| over the step, (m/s^2)^2
  double accel_range = 0;     // max - min of |a| over the step, m/s^2 (Weinberg)
  double interval_s = 0;      // since the previous step; 0 for the first
};

class StepDetector {
 public:
  explicit StepDetector(const StepDetectorSettings& settings = {});
  // Feeds one accelerometer sample; returns a step when one is confirmed
  // (with a delay of one sample after its peak).
  std::optional<DetectedStep> Update(const ImuSample& sample);
  int64_t steps() const { return steps_; }
  // Recent step intervals kept for the cadence (their median).
  static constexpr size_t kIntervals = 4;
  // Snapshot support: the mutable state (settings are not included).
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  StepDetectorSettings s_;
  int64_t last_t_ns_ = 0;
  bool started_ = false;
  double lp_ = 0, mean_ = 0;
  double prev_ = 0, prev2_ = 0;  // detrended signal, last two samples
  int64_t prev_t_ns_ = 0;
  double valley_ = 0;     // lowest value since the last peak
  double amplitude_ = 0;  // decaying recent peak amplitude
  int64_t last_step_ns_ = INT64_MIN;
  std::deque<double> intervals_s_;
  // Running moments of |a| over the current step.
  double sum_ = 0, sum2_ = 0, min_ = 1e9, max_ = -1e9;
  int64_t n_ = 0;
  int64_t steps_ = 0;
};

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_STEP_DETECTOR_H_
