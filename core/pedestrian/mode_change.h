// Carrying-mode changes and the heading offset they cause (paper section
// III.B, eq. 14): a change is confirmed when the recogniser reports the new
// mode in `confirm_windows` consecutive windows; the offset is
// theta_after - theta_before, theta_before the mean of the three of the
// last four step headings with the least variance, theta_after the mean of
// the two step headings after the change (circular means).
#ifndef HEADWAY_CORE_PEDESTRIAN_MODE_CHANGE_H_
#define HEADWAY_CORE_PEDESTRIAN_MODE_CHANGE_H_

#include <deque>
#include <optional>

#include "core/state_io.h"
#include "core/types.h"

namespace headway {

class ModeChangeDetector {
 public:
  explicit ModeChangeDetector(int confirm_windows = 2) : confirm_(confirm_windows) {}
  // Feeds one window's prediction; returns the new mode when a change is
  // confirmed (the first confirmed mode counts as a change from unknown).
  std::optional<CarryingMode> Update(CarryingMode predicted);
  CarryingMode mode() const { return mode_; }
  // Snapshot support: the mutable state (settings are not included).
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  int confirm_;
  CarryingMode mode_ = CarryingMode::kUnknown;
  CarryingMode candidate_ = CarryingMode::kUnknown;
  int count_ = 0;
};

class ModeChangeOffset {
 public:
  // Each step's heading (rad).
  void OnStepHeading(double heading_rad);
  // A confirmed mode change happened before the next step.
  void OnModeChange();
  // Eq. (14) offset, once two headings after the change have arrived;
  // returned once per change.
  std::optional<double> TakeOffset();

 private:
  std::deque<double> before_window_;  // last four headings before a change
  std::optional<double> theta_before_;
  std::deque<double> after_;
  std::optional<double> offset_;
};

// Circular mean of angles (rad).
double CircularMean(const std::deque<double>& angles);
// Eq. (14)'s theta_before: of the last four step headings, the circular
// mean of the three that agree best (all of them when three or fewer), rad.
double ConsensusHeading(const std::deque<double>& headings);

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_MODE_CHANGE_H_
