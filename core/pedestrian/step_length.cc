#include "core/pedestrian/step_length.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Dense"
#include "absl/strings/str_cat.h"

namespace headway {

double StepLengthModel::Length(const DetectedStep& s, double default_freq_hz) const {
  const double f = s.frequency_hz > 0 ? s.frequency_hz : default_freq_hz;
  return std::clamp(alpha_m_per_hz * f + beta_m_per_var * s.accel_variance + gamma_m, min_m, max_m);
}

bool StepLengthModel::IsValid(std::string* error) const {
  if (!std::isfinite(alpha_m_per_hz) || !std::isfinite(beta_m_per_var) || !std::isfinite(gamma_m)) {
    *error = "step length parameters must be finite";
  } else if (!(min_m > 0 && max_m > min_m)) {
    *error = "need 0 < min_m < max_m";
  } else {
    return true;
  }
  return false;
}

double WeinbergModel::Length(const DetectedStep& s) const {
  return k * std::pow(std::max(0.0, s.accel_range), 0.25);
}

absl::StatusOr<StepLengthModel> FitStepLengthModel(const std::vector<KnownWalk>& walks,
                                                   const StepLengthModel& prior, double ridge) {
  if (walks.empty()) return absl::InvalidArgumentError("no walks to fit");
  if (!(ridge >= 0)) return absl::InvalidArgumentError("ridge must be >= 0");
  Eigen::Matrix3d ata = Eigen::Matrix3d::Zero();
  Eigen::Vector3d atb = Eigen::Vector3d::Zero();
  for (const KnownWalk& w : walks) {
    if (w.steps.size() < 5 || !(w.distance_m > 0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("each walk needs >= 5 steps and a positive distance (got ", w.steps.size(),
                       " steps, ", w.distance_m, " m)"));
    }
    Eigen::Vector3d row = Eigen::Vector3d::Zero();  // sum f, sum var, count
    for (const DetectedStep& s : w.steps) {
      row += Eigen::Vector3d(s.frequency_hz > 0 ? s.frequency_hz : 1.8, s.accel_variance, 1.0);
    }
    // Normalise by the step count so long walks do not dominate.
    const double n = static_cast<double>(w.steps.size());
    ata += row * row.transpose() / (n * n);
    atb += row * w.distance_m / (n * n);
  }
  const Eigen::Vector3d p0(prior.alpha_m_per_hz, prior.beta_m_per_var, prior.gamma_m);
  const Eigen::Vector3d scale(0.1, 0.002, 0.1);
  const Eigen::Matrix3d reg = ridge * scale.cwiseInverse().cwiseAbs2().asDiagonal();
  const Eigen::Vector3d p = (ata + reg).ldlt().solve(atb + reg * p0);
  if (!p.allFinite()) return absl::FailedPreconditionError("step length fit is degenerate");
  StepLengthModel out = prior;
  out.alpha_m_per_hz = p(0);
  out.beta_m_per_var = p(1);
  out.gamma_m = p(2);
  return out;
}

}  // namespace headway
