#include "core/pedestrian/mode_change.h"

#include <cmath>

#include "core/geometry.h"

namespace headway {

double CircularMean(const std::deque<double>& a) {
  double s = 0, c = 0;
  for (double x : a) {
    s += std::sin(x);
    c += std::cos(x);
  }
  return std::atan2(s, c);
}

std::optional<CarryingMode> ModeChangeDetector::Update(CarryingMode predicted) {
  if (predicted == CarryingMode::kUnknown || predicted == mode_) {
    count_ = 0;
    return std::nullopt;
  }
  if (predicted != candidate_) {
    candidate_ = predicted;
    count_ = 0;
  }
  if (++count_ < confirm_) return std::nullopt;
  mode_ = candidate_;
  count_ = 0;
  return mode_;
}

void ModeChangeOffset::OnStepHeading(double h) {
  if (theta_before_) {
    after_.push_back(h);
    if (after_.size() == 2) {
      offset_ = WrapPi(CircularMean(after_) - *theta_before_);
      theta_before_.reset();
      after_.clear();
    }
    return;
  }
  before_window_.push_back(h);
  if (before_window_.size() > 4) before_window_.pop_front();
}

double ConsensusHeading(const std::deque<double>& h) {
  // Of up to four, the three with the least circular spread.
  std::deque<double> best;
  double best_spread = INFINITY;
  for (size_t skip = 0; skip < h.size(); ++skip) {
    std::deque<double> subset;
    for (size_t i = 0; i < h.size(); ++i) {
      if (i != skip || h.size() <= 3) subset.push_back(h[i]);
    }
    const double m = CircularMean(subset);
    double spread = 0;
    for (double x : subset) spread += std::pow(WrapPi(x - m), 2);
    if (spread < best_spread) {
      best_spread = spread;
      best = subset;
    }
  }
  return CircularMean(best);
}

void ModeChangeOffset::OnModeChange() {
  if (before_window_.size() < 3) return;  // too little history: no offset
  theta_before_ = ConsensusHeading(before_window_);
  before_window_.clear();
  after_.clear();
}

std::optional<double> ModeChangeOffset::TakeOffset() {
  std::optional<double> o = offset_;
  offset_.reset();
  return o;
}

}  // namespace headway

namespace headway {

template <typename Self, typename Archive>
void ModeChangeDetector::Serialize(Self& self, Archive& a) {
  a(self.mode_, self.candidate_, self.count_);
  if constexpr (Archive::kLoading)
    a.Require(IsCarryingMode(self.mode_) && IsCarryingMode(self.candidate_) && self.count_ >= 0);
}

void ModeChangeDetector::SaveState(StateWriter* w) const { Serialize(*this, *w); }
void ModeChangeDetector::LoadState(StateReader* r) { Serialize(*this, *r); }

}  // namespace headway
