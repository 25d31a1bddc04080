// Walking heading from acceleration projected along the walking direction
// (paper Algorithm 1, section II.B), evaluated at every step.
//
// kPaper (Algorithm 1 as written): band-pass each device axis with the
//   elliptic filter tied to the step frequency (pass band [f/2, f]), rotate
//   the filtered vector into ENU with the AHRS attitude, sum its horizontal
//   part between step i-2 and step i, heading = atan2(S_east, S_north).
// kPrincipalAxis (our improvement): rotate first (so attitude changes do not
//   leak through the filter state), band-pass the east/north components
//   with a low-order filter, take the principal axis of the horizontal
//   acceleration over the same two-step window, and pick its sign from gait
//   physics: walking is an inverted pendulum, forward speed peaks when the
//   centre of mass is lowest (v_f ~ cos, height ~ -cos), so the forward
//   acceleration leads the vertical one by a quarter step: a_f(t) ~
//   a_z(t + T/4). The axis is oriented so that its projection correlates
//   positively with the vertical acceleration a quarter step later (each
//   step on its own: no error propagates). The
//   two-step sum of a step-periodic signal nearly cancels, so the paper's
//   sign is a coin toss. Measured on simulation with the true attitude and steps:
//   the 12th-order 80 dB filter rings for ~8 s (poles at radius 0.9987 at
//   100 Hz), so every turn's centripetal acceleration dominates the next
//   steps: 46 deg axis error, against 7 deg with 4th order / 40 dB.
// Both then apply eq. (16) smoothing with the last heading unless eq. (17)
// detects a turn (gyro rotation over the step or a large heading change).
//
// Headings: radians clockwise from the ENU frame's north (the AHRS's
// magnetic north).
#ifndef HEADWAY_CORE_PEDESTRIAN_HEADING_ESTIMATOR_H_
#define HEADWAY_CORE_PEDESTRIAN_HEADING_ESTIMATOR_H_

#include <cmath>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "core/dsp/elliptic.h"
#include "core/pedestrian/step_detector.h"
#include "core/types.h"

namespace headway {

enum class HeadingMethod { kPaper, kPrincipalAxis };

// Eqs. (16-17): a new heading is blended with the last one, except on a turn.
struct HeadingSmoothing {
  double alpha = 0.5;  // eq. (16): theta = alpha theta_now + (1 - alpha) theta_last; 1 = none
  // Eq. (17): a turn when the gyro's |w| integrated over the step exceeds
  // turn_rotation_rad, or the new heading differs by > turn_heading_rad.
  double turn_rotation_rad = 0.35;
  double turn_heading_rad = 0.5;

  bool IsTurn(double rotation_rad, double heading_change_rad) const {
    return rotation_rad > turn_rotation_rad || std::abs(heading_change_rad) > turn_heading_rad;
  }
  bool IsValid(std::string* error) const;
};

struct HeadingSettings {
  HeadingMethod method = HeadingMethod::kPrincipalAxis;
  int filter_order = 4;  // band-pass order; the paper's Table 1 has 12
  double ripple_db = 1, attenuation_db = 40;
  // Algorithm 1 exactly as the paper specifies it.
  static HeadingSettings Paper();
  double redesign_quantum_hz = 0.05;    // filters cached per quantised step frequency
  double redesign_hysteresis_hz = 0.2;  // re-design only when the cadence moves this much
  double default_step_hz = 1.8;         // until the detector reports a cadence
  HeadingSmoothing smoothing;           // eqs. (16-17)
  // Below this normalised correlation the gait sign is not trusted and the
  // sign nearest the last heading is kept (kPrincipalAxis).
  double sign_min_correlation = 0.2;  // dimensionless

  bool IsValid(std::string* error) const;
};

class HeadingEstimator {
 public:
  explicit HeadingEstimator(const HeadingSettings& settings = {});

  // Feeds a merged sample and the AHRS attitude (device -> ENU) after it.
  void AddSample(const ImuSample& sample, const Eigen::Quaterniond& device_to_enu);
  // At a detected step: the walking heading, or nullopt until two steps of
  // data exist.
  std::optional<double> OnStep(const DetectedStep& step);

 private:
  struct Entry {
    int64_t t_ns;
    Eigen::Vector2d h;  // filtered horizontal acceleration (east, north)
    double v;           // filtered vertical acceleration (kPrincipalAxis)
    double dt_s;
  };
  void EnsureFilters(double step_hz);

  HeadingSettings s_;
  double fs_hz_ = 0;  // estimated sample rate
  int64_t last_t_ns_ = 0;
  int64_t samples_ = 0;
  int quantum_ = -1;
  std::map<int, std::vector<dsp::Sos>> cache_;
  dsp::SosFilter filters_[3];
  std::deque<Entry> window_;
  std::deque<int64_t> steps_ns_;
  double rotation_since_step_rad_ = 0;
  std::optional<double> last_heading_;
};

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_HEADING_ESTIMATOR_H_
