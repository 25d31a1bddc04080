// Walking direction relative to the phone, learnt from the gait while the
// carrying mode holds (what eq. (14) needs at a mode change and what
// Algorithm 1 is for).
//
// Per step: the horizontal ENU acceleration, band-passed around walking
// cadences (forward sway is at the step frequency, lateral sway at half of
// it), has its principal axis along the walking direction over a stride;
// the sign comes from gait
// physics (inverted pendulum: forward acceleration leads the vertical one
// by a quarter step, see heading_estimator.h). One step's answer is poor on
// real walks (40-50 deg RMSE on the Inria walks with the motion-capture
// attitude), but the *device-frame* direction of walking is constant while
// the phone is carried the same way, whatever the walker's turns: so each
// step's axis is taken into the device frame and averaged there (weighted
// by how elongated the step's acceleration was), and the walking heading
// at a step is that averaged direction taken back into ENU with the
// attitude of the moment (no lag through turns). Reset() starts the
// average afresh (the pipeline does when the phone's tilt moves).
//
// Memory and cost are constant per sample: per-step sums, no sample window.
// Headings: radians clockwise from the ENU frame's north.
#ifndef HEADWAY_CORE_PEDESTRIAN_WALKING_DIRECTION_H_
#define HEADWAY_CORE_PEDESTRIAN_WALKING_DIRECTION_H_

#include <array>
#include <cmath>
#include <cstdint>
#include <deque>
#include <optional>
#include <string>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "core/dsp/elliptic.h"
#include "core/state_io.h"
#include "core/types.h"

namespace headway {

struct WalkingDirectionSettings {
  // Band-pass centre and quality factor (bandwidth = band_hz / band_q). Not
  // tied to the detector's cadence: slow walkers' steps are often detected
  // once per stride, and a band at the stride frequency passes the lateral
  // sway instead of the forward one. 1.6 Hz / 1.0 passes ~1-2.6 Hz.
  // Defaults tuned on Inria walker Guillaume (docs/heading.md).
  double band_hz = 1.6;
  double band_q = 1.0;
  int axis_steps = 2;         // principal axis over this many steps (one stride)
  double average_steps = 30;  // time constant of the device-frame average, steps
  // A heading is reported once this many steps are averaged and the average
  // is this long (0..1: 1 = every step agreed); before, not known yet.
  int min_steps = 3;
  double min_confidence = 0.2;

  bool IsValid(std::string* error) const;
};

class WalkingDirectionEstimator {
 public:
  explicit WalkingDirectionEstimator(const WalkingDirectionSettings& settings = {});

  // Feeds a merged sample and the AHRS attitude (device -> ENU) after it.
  void AddSample(const ImuSample& sample, const Eigen::Quaterniond& device_to_enu);
  // At a detected step: the walking heading now, or nullopt while the
  // device-frame direction is not known yet.
  std::optional<double> OnStep();
  // The phone is carried differently from now on: forget the direction.
  void Reset();
  // Snapshot support: the mutable state (settings are not included).
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);

  // Walking direction in the device frame (unit; zero before any step) and
  // how well the steps agree on it (0..1).
  Eigen::Vector3d device_direction() const;
  double confidence() const;

 private:
  // Samples in one step's sums (restarted past it: 2.8 h at 100 Hz) and in
  // the quarter-step delay line (~26 kHz).
  static constexpr int kMaxStepSamples = 1'000'000;
  static constexpr size_t kMaxDelaySamples = 4096;
  struct StepSums {
    double ee = 0, nn = 0, en = 0;                 // horizontal acceleration second moments
    Eigen::Vector2d hv = Eigen::Vector2d::Zero();  // sum h(t - T/4) v(t)
    Eigen::Matrix3d r = Eigen::Matrix3d::Zero();   // sum of device -> ENU rotations
    int n = 0;
    template <typename Self, typename Archive>
    static void Serialize(Self& s, Archive& a) {
      a(s.ee, s.nn, s.en, s.hv, s.r);
      a.template As<int32_t>(s.n);
      if constexpr (Archive::kLoading) {
        a.Require(std::isfinite(s.ee + s.nn + s.en) && s.hv.allFinite() && s.r.allFinite() &&
                  s.n >= 0 && s.n <= kMaxStepSamples);
      }
    }
  };
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  WalkingDirectionSettings s_;
  bool tuned_ = false;
  static constexpr int kRateIntervals = 21;
  std::array<double, kRateIntervals> intervals_s_{};
  int rate_intervals_ = 0;
  int64_t last_t_ns_ = 0;
  bool started_ = false;  // a sample has been seen
  dsp::SosFilter east_, north_, up_;
  std::deque<std::pair<int64_t, Eigen::Vector2d>> delay_;  // filtered h over a quarter step
  Eigen::Matrix3d last_r_ = Eigen::Matrix3d::Identity();   // latest device -> ENU
  StepSums current_;
  std::deque<StepSums> steps_;                     // the last axis_steps steps
  Eigen::Vector3d sum_ = Eigen::Vector3d::Zero();  // weighted device-frame directions
  double weight_ = 0;
  int averaged_ = 0;  // steps in the average since the last reset
};

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_WALKING_DIRECTION_H_
