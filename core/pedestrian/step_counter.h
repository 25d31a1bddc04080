// Counts steps the way a phone's step counter does: only in bouts of
// walking. A bout opens when `bout_min_steps` detections follow each other
// with intervals that agree (the longest at most bout_max_interval_ratio
// times the shortest); the opening detections count then, and every later
// one until a pause of bout_gap_s or more. Putting a phone into a pocket or taking
// it out gives a few irregular peaks, which no bout takes. The positioning
// pipeline moves on every detected step; this is the count a user reads.
#ifndef HEADWAY_CORE_PEDESTRIAN_STEP_COUNTER_H_
#define HEADWAY_CORE_PEDESTRIAN_STEP_COUNTER_H_

#include <cstdint>
#include <deque>
#include <string>

namespace headway {

// Defaults tuned by `headway tune-steps` on oxford-steps-optimisation/, over
// the detections of the detector that search found (the shipped
// StepDetectorSettings; docs/heading.md); bout_min_steps 1 counts every
// detection.
struct StepCounterSettings {
  int bout_min_steps = 8;
  double bout_gap_s = 1.2;               // a pause this long or longer ends a bout, s
  double bout_max_interval_ratio = 2.0;  // opening intervals' longest / shortest
  bool IsValid(std::string* error) const;
};

class StepCounter {
 public:
  explicit StepCounter(const StepCounterSettings& settings = {});
  // A detected step at t_ns (non-decreasing).
  void OnStep(int64_t t_ns);
  int64_t steps() const { return steps_; }            // counted, in bouts
  int64_t detections() const { return detections_; }  // every OnStep

 private:
  StepCounterSettings s_;
  std::deque<int64_t> pending_;  // the last detections outside a bout
  bool in_bout_ = false;
  int64_t last_ns_ = 0;  // the previous detection (none while detections_ == 0)
  int64_t steps_ = 0, detections_ = 0;
};

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_STEP_COUNTER_H_
