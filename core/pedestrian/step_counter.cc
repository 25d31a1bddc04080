#include "core/pedestrian/step_counter.h"

#include <algorithm>
#include <cmath>

namespace headway {

bool StepCounterSettings::IsValid(std::string* error) const {
  if (bout_min_steps < 1 || bout_min_steps > 100) {
    *error = "bout_min_steps must be in [1, 100]";
    return false;
  }
  if (!(bout_gap_s > 0 && bout_gap_s <= 60)) {
    *error = "bout_gap_s must be in (0, 60] s";
    return false;
  }
  if (!(bout_max_interval_ratio >= 1)) {
    *error = "bout_max_interval_ratio must be >= 1";
    return false;
  }
  return true;
}

StepCounter::StepCounter(const StepCounterSettings& settings) : s_(settings) {}

void StepCounter::OnStep(int64_t t_ns) {
  ++detections_;
  // In double: any two int64 times, however far apart, compare safely.
  const bool paused =
      detections_ > 1 &&
      (t_ns < last_ns_ ||
       (static_cast<double>(t_ns) - static_cast<double>(last_ns_)) * 1e-9 >= s_.bout_gap_s);
  last_ns_ = t_ns;
  if (paused) {
    in_bout_ = false;
    pending_.clear();
  }
  if (in_bout_) {
    ++steps_;
    return;
  }
  pending_.push_back(t_ns);
  if (static_cast<int>(pending_.size()) > s_.bout_min_steps) pending_.pop_front();
  if (static_cast<int>(pending_.size()) < s_.bout_min_steps) return;
  int64_t shortest = INT64_MAX, longest = 0;
  for (size_t i = 1; i < pending_.size(); ++i) {
    const int64_t d = pending_[i] - pending_[i - 1];
    shortest = std::min(shortest, d);
    longest = std::max(longest, d);
  }
  // One detection (bout_min_steps 1) has no interval to judge.
  if (pending_.size() > 1 &&
      !(shortest > 0 && static_cast<double>(longest) <= s_.bout_max_interval_ratio * shortest)) {
    return;
  }
  steps_ += static_cast<int64_t>(pending_.size());
  pending_.clear();
  in_bout_ = true;
}

}  // namespace headway
