#include "core/pedestrian/walking_direction.h"

#include <algorithm>
#include <cmath>

#include "core/geometry.h"

namespace headway {

bool WalkingDirectionSettings::IsValid(std::string* error) const {
  if (!(band_q > 0.3 && band_q < 20)) {
    *error = "band_q must be in (0.3, 20)";
  } else if (axis_steps < 1 || axis_steps > 8) {
    *error = "axis_steps must be in [1, 8]";
  } else if (!(average_steps >= 1)) {
    *error = "average_steps must be >= 1";
  } else if (!(band_hz >= 0.5 && band_hz <= 4)) {
    *error = "band_hz must be in [0.5, 4] Hz";
  } else if (min_steps < 1 || min_steps > 1000) {
    *error = "min_steps must be in [1, 1000]";
  } else if (!(min_confidence >= 0 && min_confidence < 1)) {
    *error = "min_confidence must be in [0, 1)";
  } else {
    return true;
  }
  return false;
}

WalkingDirectionEstimator::WalkingDirectionEstimator(const WalkingDirectionSettings& settings)
    : s_(settings) {}

void WalkingDirectionEstimator::AddSample(const ImuSample& sample,
                                          const Eigen::Quaterniond& device_to_enu) {
  if (!sample.has_accel) return;
  if (started_ && sample.t_ns < last_t_ns_) delay_.clear();  // the clock went back
  // The rate from the median interval: robust to a missed or doubled sample.
  if (!tuned_ && started_ && sample.t_ns > last_t_ns_ && rate_intervals_ < kRateIntervals)
    intervals_s_[rate_intervals_++] = NsToS(sample.t_ns - last_t_ns_);
  started_ = true;
  last_t_ns_ = sample.t_ns;
  if (!tuned_) {
    if (rate_intervals_ < kRateIntervals) return;
    std::array<double, kRateIntervals> sorted = intervals_s_;
    std::nth_element(sorted.begin(), sorted.begin() + kRateIntervals / 2, sorted.end());
    const double fs_hz = 1 / sorted[kRateIntervals / 2];
    if (s_.band_hz > fs_hz / 4) {  // too slow a sample rate for the gait: try again
      rate_intervals_ = 0;
      return;
    }
    const dsp::Sos sos = dsp::ResonatorBandpass(s_.band_hz, s_.band_q, fs_hz);
    for (dsp::SosFilter* f : {&east_, &north_, &up_}) f->SetSections({sos});
    tuned_ = true;
  }
  const Eigen::Matrix3d r = device_to_enu.toRotationMatrix();
  const Eigen::Vector3d a = r * sample.accel_mps2;
  const Eigen::Vector2d h(east_.Process(a.x()), north_.Process(a.y()));
  const double v = up_.Process(a.z());
  // h a quarter step ago, for the gait sign.
  const int64_t lag_ns = SToNs(0.25 / s_.band_hz);
  delay_.emplace_back(sample.t_ns, h);
  while (delay_.size() > 1 &&
         (delay_[1].first <= sample.t_ns - lag_ns || delay_.size() > kMaxDelaySamples))
    delay_.pop_front();
  // A phone that lies still for hours makes no step: its sums start again
  // (a step's few seconds are all a direction needs, and snapshots bound n).
  if (current_.n >= kMaxStepSamples) current_ = StepSums();
  StepSums& c = current_;
  c.ee += h.x() * h.x();
  c.nn += h.y() * h.y();
  c.en += h.x() * h.y();
  if (delay_.front().first <= sample.t_ns - lag_ns) c.hv += delay_.front().second * v;
  c.r += r;
  ++c.n;
  last_r_ = r;
}

std::optional<double> WalkingDirectionEstimator::OnStep() {
  steps_.push_back(current_);
  current_ = StepSums();
  while (static_cast<int>(steps_.size()) > s_.axis_steps) steps_.pop_front();
  if (static_cast<int>(steps_.size()) < s_.axis_steps) return std::nullopt;
  StepSums w;
  for (const StepSums& st : steps_) {
    w.ee += st.ee;
    w.nn += st.nn;
    w.en += st.en;
    w.hv += st.hv;
    w.r += st.r;
    w.n += st.n;
  }
  if (w.n < 4 || w.ee + w.nn <= 0) return std::nullopt;
  // Principal axis of [[ee, en], [en, nn]] and how elongated it is.
  const double axis_angle = 0.5 * std::atan2(2 * w.en, w.ee - w.nn);  // from east, CCW
  Eigen::Vector2d axis(std::cos(axis_angle), std::sin(axis_angle));
  const double elongation = std::hypot(w.ee - w.nn, 2 * w.en) / (w.ee + w.nn);  // 0..1
  if (axis.dot(w.hv) < 0) axis = -axis;  // forward leads vertical by T/4
  const double weight = elongation;
  const Eigen::Matrix3d mean_r = w.r / w.n;
  const Eigen::Vector3d in_device = mean_r.transpose() * Eigen::Vector3d(axis.x(), axis.y(), 0);
  if (in_device.norm() > 1e-6) {
    const double alpha = std::max(1.0 / s_.average_steps, 1.0 / (averaged_ + 1));
    sum_ = (1 - alpha) * sum_ + alpha * weight * in_device.normalized();
    weight_ = (1 - alpha) * weight_ + alpha * weight;
    ++averaged_;
  }
  if (averaged_ < s_.min_steps || confidence() < s_.min_confidence) return std::nullopt;
  // The direction is fixed to the phone: the attitude now carries it
  // through turns without the window's lag.
  const Eigen::Vector3d enu = last_r_ * device_direction();
  if (enu.head<2>().norm() < 1e-3) return std::nullopt;  // walking along the vertical: no
  return HeadingOf(enu.x(), enu.y());
}

template <typename Self, typename Archive>
void WalkingDirectionEstimator::Serialize(Self& self, Archive& a) {
  a(self.tuned_, self.intervals_s_);
  a.template As<int32_t>(self.rate_intervals_);
  a(self.last_t_ns_, self.started_, self.east_, self.north_, self.up_);
  // The quarter-step delay line (pairs are written as their halves).
  uint64_t delay = self.delay_.size();
  a(delay);
  if constexpr (Archive::kLoading) {
    a.Require(delay <= kMaxDelaySamples);
    if (a.failed()) return;
    self.delay_.assign(delay, {int64_t{0}, Eigen::Vector2d::Zero()});
  }
  int64_t previous_ns = INT64_MIN;
  for (auto& [t_ns, h] : self.delay_) {
    a(t_ns, h);
    if constexpr (Archive::kLoading) {
      // In time order and not after the last sample (or the line never drains).
      a.Require(t_ns >= previous_ns && t_ns <= self.last_t_ns_ && h.allFinite());
      if (a.failed()) return;
      previous_ns = t_ns;
    }
  }
  a(self.last_r_, self.current_, self.steps_, self.sum_, self.weight_);
  a.template As<int32_t>(self.averaged_);
  if constexpr (Archive::kLoading) {
    a.Require(self.rate_intervals_ >= 0 && self.rate_intervals_ <= kRateIntervals &&
              AllWithin(self.intervals_s_.data(), self.intervals_s_.size(), 0.0, 3600.0) &&
              self.last_r_.allFinite() && self.steps_.size() <= 8 && self.averaged_ >= 0 &&
              self.sum_.allFinite() && std::isfinite(self.weight_));
  }
}

void WalkingDirectionEstimator::SaveState(StateWriter* w) const { Serialize(*this, *w); }
void WalkingDirectionEstimator::LoadState(StateReader* r) { Serialize(*this, *r); }

void WalkingDirectionEstimator::Reset() {
  steps_.clear();  // a stride straddling the change belongs to neither carry
  current_ = StepSums();
  sum_.setZero();
  weight_ = 0;
  averaged_ = 0;
}

Eigen::Vector3d WalkingDirectionEstimator::device_direction() const {
  const double n = sum_.norm();
  return n > 0 ? Eigen::Vector3d(sum_ / n) : Eigen::Vector3d::Zero();
}

double WalkingDirectionEstimator::confidence() const {
  return weight_ > 0 ? sum_.norm() / weight_ : 0.0;
}

}  // namespace headway
