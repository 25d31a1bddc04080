// The PDR heading of each step as the pipeline gives it to the filter: the
// attitude's yaw over the step (over the gait cycle where the phone swings
// from side to side), rotated to map north, the eq. (17) turn test, and the
// eq. (16) feedback that moves part of the filter's heading bias into it.
#ifndef HEADWAY_CORE_PIPELINE_STEP_HEADING_H_
#define HEADWAY_CORE_PIPELINE_STEP_HEADING_H_

#include <optional>
#include <string>

#include "Eigen/Geometry"
#include "core/filter/filter.h"
#include "core/pedestrian/heading_estimator.h"
#include "core/state_io.h"

namespace headway {

struct HeadingOptions {
  // Eqs. (16-17) feedback: measured, off by default (on the simulated walks
  // the filtered track steers the heading wrong as often as right;
  // docs/positioning.md, ablations).
  bool feedback = false;
  HeadingSmoothing smoothing;  // eq. (16)'s alpha (share of the new heading kept), eq. (17)
  // Feedback only while the filter's heading spread is below this (e.g. not
  // while two motion-label sets disagree), rad.
  double max_heading_std_rad = 0.35;
  // Bound of the feedback correction (it corrects compass error, which is
  // small; a lost cloud must not steer the heading anywhere), rad.
  double max_feedback_rad = 0.5;

  bool IsValid(std::string* error) const;
};

class StepHeading {
 public:
  explicit StepHeading(const HeadingOptions& options) : o_(options) {}

  // Each AHRS attitude between two steps (device -> ENU).
  void OnAttitude(const Eigen::Quaterniond& q);
  // |world yaw rate| * dt for eq. (17), rad.
  void OnRotation(double rad) { rotation_rad_ += rad; }
  // False until an attitude arrives: steps before it have no heading.
  bool HasAttitude() const { return yaw_s_ != 0 || yaw_c_ != 0; }

  struct Step {
    double base_rad;  // device heading over the step (or cycle), map frame
    double own_rad;   // ... over this step alone
    bool turning;     // eq. (17)
  };
  // Closes a step. `cycle`: average over the gait cycle (two steps), for
  // swinging hands and pockets, which alternate left and right of the
  // walking direction; otherwise over the step, which follows turns without
  // lag.
  Step OnStep(bool cycle, double map_from_magnetic_rad);

  // Added to the device heading by the feedback, rad.
  double correction_rad() const { return correction_rad_; }
  // Eq. (16) with theta_last from the filtered track. Returns the shift to
  // take off the filter's heading bias, or nullopt when there is no
  // feedback at this step.
  std::optional<double> Feedback(const filter::FilterEstimate& fe, bool turning);

  void SaveState(StateWriter* w) const { Serialize(*this, *w); }
  void LoadState(StateReader* r) { Serialize(*this, *r); }

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& h, Archive& a) {
    a(h.yaw_s_, h.yaw_c_, h.prev_yaw_s_, h.prev_yaw_c_, h.rotation_rad_, h.correction_rad_,
      h.last_base_rad_);
  }

  HeadingOptions o_;
  double yaw_s_ = 0, yaw_c_ = 0;            // device heading since the last step
  double prev_yaw_s_ = 0, prev_yaw_c_ = 0;  // over the step before (a gait cycle is two)
  double rotation_rad_ = 0;                 // |world yaw rate| integrated since the last step
  double correction_rad_ = 0;               // eq. (16) feedback so far
  std::optional<double> last_base_rad_;
};

}  // namespace headway

#endif  // HEADWAY_CORE_PIPELINE_STEP_HEADING_H_
