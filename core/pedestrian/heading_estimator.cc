#include "core/pedestrian/heading_estimator.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Eigenvalues"
#include "core/geometry.h"

namespace headway {

bool HeadingSmoothing::IsValid(std::string* error) const {
  if (!(alpha >= 0 && alpha <= 1)) {
    *error = "alpha must be in [0, 1]";
  } else if (!(turn_rotation_rad > 0 && turn_heading_rad > 0)) {
    *error = "turn_rotation_rad and turn_heading_rad must be > 0";
  } else {
    return true;
  }
  return false;
}

bool HeadingSettings::IsValid(std::string* error) const {
  std::string e;
  if (filter_order < 2 || filter_order > 24 || filter_order % 2) {
    *error = "filter_order must be even, in [2, 24]";
  } else if (!(ripple_db > 0 && attenuation_db > ripple_db)) {
    *error = "need 0 < ripple_db < attenuation_db";
  } else if (!(redesign_quantum_hz > 0 && redesign_hysteresis_hz >= 0 && default_step_hz > 0.5)) {
    *error = "redesign_quantum_hz > 0, redesign_hysteresis_hz >= 0, default_step_hz > 0.5 required";
  } else if (!smoothing.IsValid(&e)) {
    *error = "smoothing: " + e;
  } else {
    return true;
  }
  return false;
}

HeadingSettings HeadingSettings::Paper() {
  HeadingSettings s;
  s.method = HeadingMethod::kPaper;
  s.filter_order = 12;
  s.ripple_db = 3;
  s.attenuation_db = 80;
  return s;
}

HeadingEstimator::HeadingEstimator(const HeadingSettings& settings) : s_(settings) {}

void HeadingEstimator::EnsureFilters(double step_hz) {
  if (fs_hz_ <= 0) return;
  const int q = static_cast<int>(std::lround(step_hz / s_.redesign_quantum_hz));
  if (q == quantum_) return;
  // Hysteresis: the narrow, high-Q sections ring for seconds after a
  // coefficient change, so only re-design for a real change of cadence.
  if (quantum_ >= 0 && std::abs(q - quantum_) * s_.redesign_quantum_hz < s_.redesign_hysteresis_hz)
    return;
  auto it = cache_.find(q);
  if (it == cache_.end()) {
    const double f = q * s_.redesign_quantum_hz;
    absl::StatusOr<std::vector<dsp::Sos>> sos = dsp::DesignEllipticBandpass(
        s_.filter_order, s_.ripple_db, s_.attenuation_db, f / 2, f, fs_hz_);
    if (!sos.ok()) return;  // cadence outside what the rate supports: keep the old filter
    it = cache_.emplace(q, *std::move(sos)).first;
  }
  for (auto& f : filters_) f = dsp::SosFilter(it->second);
  quantum_ = q;
}

void HeadingEstimator::AddSample(const ImuSample& sample, const Eigen::Quaterniond& device_to_enu) {
  if (!sample.has_accel) return;
  if (samples_++ > 0) {
    const double dt = NsToS(sample.t_ns - last_t_ns_);
    if (dt > 0 && dt < 0.5) fs_hz_ = fs_hz_ <= 0 ? 1 / dt : 0.99 * fs_hz_ + 0.01 / dt;
  }
  const double dt = samples_ > 1 ? std::clamp(NsToS(sample.t_ns - last_t_ns_), 0.0, 0.1) : 0.0;
  last_t_ns_ = sample.t_ns;
  if (sample.has_gyro) rotation_since_step_rad_ += sample.gyro_radps.norm() * dt;
  if (samples_ < 20) return;  // rate estimate settles
  EnsureFilters(quantum_ < 0 ? s_.default_step_hz : quantum_ * s_.redesign_quantum_hz);
  if (quantum_ < 0) return;
  Eigen::Vector2d h;
  double v = 0;
  if (s_.method == HeadingMethod::kPaper) {
    const Eigen::Vector3d a = sample.accel_mps2;
    const Eigen::Vector3d f(filters_[0].Process(a.x()), filters_[1].Process(a.y()),
                            filters_[2].Process(a.z()));
    const Eigen::Vector3d enu = device_to_enu * f;
    h = enu.head<2>();
  } else {
    const Eigen::Vector3d enu = device_to_enu * sample.accel_mps2;
    h = Eigen::Vector2d(filters_[0].Process(enu.x()), filters_[1].Process(enu.y()));
    v = filters_[2].Process(enu.z());
  }
  window_.push_back({sample.t_ns, h, v, dt});
  // Keep a little more than two steps at the slowest cadence.
  while (!window_.empty() && NsToS(sample.t_ns - window_.front().t_ns) > 3.5) window_.pop_front();
}

std::optional<double> HeadingEstimator::OnStep(const DetectedStep& step) {
  if (step.frequency_hz > 0.5 && fs_hz_ > 0) EnsureFilters(step.frequency_hz);
  steps_ns_.push_back(step.t_ns);
  if (steps_ns_.size() > 3) steps_ns_.pop_front();
  const double rotation = rotation_since_step_rad_;
  rotation_since_step_rad_ = 0;
  if (steps_ns_.size() < 3) return std::nullopt;
  const int64_t from = steps_ns_.front(), to = steps_ns_.back();
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
  int n = 0;
  for (const Entry& e : window_) {
    if (e.t_ns <= from || e.t_ns > to) continue;
    sum += e.h * e.dt_s;
    cov += e.h * e.h.transpose();
    ++n;
  }
  if (n < 4) return std::nullopt;
  double heading;
  if (s_.method == HeadingMethod::kPaper) {
    heading = HeadingOf(sum.x(), sum.y());
  } else {
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(cov);
    Eigen::Vector2d axis = eig.eigenvectors().col(1);
    // Sign: the forward acceleration now matches the vertical acceleration
    // a quarter step later.
    const double step_s = NsToS(to - from) / 2;
    const int64_t lag_ns = SToNs(step_s / 4);
    double corr = 0, vv = 0, pp = 0;
    size_t j = 0;  // index of the entry a quarter step earlier
    for (size_t i = 0; i < window_.size(); ++i) {
      const Entry& e = window_[i];
      if (e.t_ns <= from || e.t_ns > to) continue;
      while (j + 1 < window_.size() && window_[j + 1].t_ns <= e.t_ns - lag_ns) ++j;
      const double p = axis.dot(window_[j].h);
      corr += e.v * p;
      vv += e.v * e.v;
      pp += p * p;
    }
    const double ncorr = vv > 0 && pp > 0 ? corr / std::sqrt(vv * pp) : 0;
    if (std::abs(ncorr) >= s_.sign_min_correlation || !last_heading_) {
      if (corr < 0) axis = -axis;
    } else if (axis.dot(Eigen::Vector2d(std::sin(*last_heading_), std::cos(*last_heading_))) < 0) {
      axis = -axis;  // weak gait signature: stay consistent with the last heading
    }
    heading = HeadingOf(axis.x(), axis.y());
  }
  if (last_heading_) {
    const double change = WrapPi(heading - *last_heading_);
    if (!s_.smoothing.IsTurn(rotation, change))
      heading = WrapPi(*last_heading_ + s_.smoothing.alpha * change);  // eq. (16)
  }
  last_heading_ = heading;
  return heading;
}

}  // namespace headway
