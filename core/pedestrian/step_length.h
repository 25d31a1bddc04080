// Step length models: the paper's eq. (10), L = alpha*f + beta*var + gamma
// (f the step frequency, var the variance of |a| over the step), with a
// per-user least-squares fit from walks of known length, and Weinberg's
// L = K * (a_max - a_min)^(1/4) as a baseline.
#ifndef HEADWAY_CORE_PEDESTRIAN_STEP_LENGTH_H_
#define HEADWAY_CORE_PEDESTRIAN_STEP_LENGTH_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/pedestrian/step_detector.h"

namespace headway {

struct StepLengthModel {
  // Defaults: per-step least squares of the detector's own f and var
  // against true step lengths on 64 simulated walks (16 walkers x 4 modes,
  // cadence 1.6-1.9 Hz): RMS 0.106 m per step (docs/heading.md).
  double alpha_m_per_hz = 0.547;
  double beta_m_per_var = 0.00016;  // m / (m/s^2)^2
  double gamma_m = -0.239;
  double min_m = 0.2, max_m = 1.4;  // clamp

  double Length(const DetectedStep& s, double default_freq_hz = 1.8) const;
  bool IsValid(std::string* error) const;

  // The fitted parameters (the clamp is a setting).
  template <typename Self, typename Archive>
  static void Serialize(Self& m, Archive& a) {
    a(m.alpha_m_per_hz, m.beta_m_per_var, m.gamma_m);
  }
};

struct WeinbergModel {
  double k = 0.428;  // m / (m/s^2)^(1/4), same simulated walks: RMS 0.129 m
  double Length(const DetectedStep& s) const;
};

// A walk whose length is known (surveyed, or a lap of a known course).
struct KnownWalk {
  std::vector<DetectedStep> steps;
  double distance_m = 0;
};

// Fits alpha, beta, gamma to walks of known length: each walk gives
// mean_i L_i = distance / steps, linear in the parameters. Walks at one
// cadence cannot separate alpha from gamma, so a ridge term pulls towards
// `prior`, each parameter scaled by its typical spread (0.1 m/Hz, 0.002,
// 0.1 m); `ridge` weighs it against the data (metres^2).
absl::StatusOr<StepLengthModel> FitStepLengthModel(const std::vector<KnownWalk>& walks,
                                                   const StepLengthModel& prior = {},
                                                   double ridge = 1e-4);

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_STEP_LENGTH_H_
