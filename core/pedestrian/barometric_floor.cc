#include "core/pedestrian/barometric_floor.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace headway {
namespace {

// The slow average's time constant: this much longer than the fast one, s.
constexpr double kSlowExtraS = 2.0;

}  // namespace

bool BarometricFloorSettings::IsValid(std::string* error) const {
  if (!(floor_height_m >= 1 && floor_height_m <= 20)) {
    *error = "floor_height_m must be within [1, 20]";
    return false;
  }
  if (!(hysteresis_floors >= 0 && hysteresis_floors < 0.5)) {
    *error = "hysteresis_floors must be within [0, 0.5)";
    return false;
  }
  if (!(smoothing_s >= 0 && smoothing_s <= 60)) {
    *error = "smoothing_s must be within [0, 60]";
    return false;
  }
  if (!(climb_speed_mps > 0 && climb_speed_mps <= 10)) {
    *error = "climb_speed_mps must be within (0, 10]";
    return false;
  }
  return true;
}

double HeightFromPressureM(double hpa, double reference_hpa) {
  // h = 44330.8 m * (1 - (p / p0)^(1 / 5.25588)), standard atmosphere.
  return 44330.8 * (1 - std::pow(hpa / reference_hpa, 1 / 5.25588));
}

BarometricFloorTracker::BarometricFloorTracker(const BarometricFloorSettings& settings)
    : s_(settings) {}

void BarometricFloorTracker::Reset(int floor) {
  reset_pending_ = true;
  reference_floor_ = floor_ = std::clamp(floor, -kMaxFloor, kMaxFloor);
}

absl::Status BarometricFloorTracker::Check(const PressureSample& p,
                                           std::optional<int64_t> after_t_ns) const {
  if (!(p.pressure_hpa >= 300 && p.pressure_hpa <= 1100)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pressure ", p.pressure_hpa, " hPa: outside 300-1100 hPa"));
  }
  if (!after_t_ns && have_last_) after_t_ns = last_t_ns_;
  if (after_t_ns && p.t_ns <= *after_t_ns) {
    return absl::InvalidArgumentError(
        absl::StrCat("pressure at t_ns ", p.t_ns, " is not after the previous one"));
  }
  return absl::OkStatus();
}

absl::Status BarometricFloorTracker::Update(const PressureSample& p) {
  if (absl::Status st = Check(p); !st.ok()) return st;
  // Readings far apart in int64 time must not overflow.
  const double dt_s = have_last_ ? static_cast<double>(AbsDiffNs(p.t_ns, last_t_ns_)) * 1e-9 : 0;
  const double slow_s = s_.smoothing_s + kSlowExtraS;
  if (!have_last_ || dt_s > 10 * slow_s) {
    // Start, or after a gap: no stale average.
    smoothed_hpa_ = slow_hpa_ = p.pressure_hpa;
  } else {
    const double a = s_.smoothing_s > 0 ? 1 - std::exp(-dt_s / s_.smoothing_s) : 1.0;
    smoothed_hpa_ += a * (p.pressure_hpa - smoothed_hpa_);
    slow_hpa_ += (1 - std::exp(-dt_s / slow_s)) * (p.pressure_hpa - slow_hpa_);
  }
  have_last_ = true;
  last_t_ns_ = p.t_ns;
  if (reset_pending_) {
    reference_hpa_ = smoothed_hpa_;
    have_reference_ = true;
    reset_pending_ = false;
  }
  if (!have_reference_) return absl::OkStatus();
  height_m_ = HeightFromPressureM(smoothed_hpa_, reference_hpa_);
  const double storeys = height_m_ / s_.floor_height_m;
  const int current = floor_ - reference_floor_;
  // The hysteresis keeps a standing walker's floor from flickering with the
  // pressure's noise and drift. On the stairs the height is moving, and a
  // storey lower than floor_height_m (0.65 of a storey short of the next
  // floor's height, not just 0.5) must still count: a change the way the
  // walker is climbing needs half a storey. A change back against the
  // climb (noise at a landing near half a storey) still needs the
  // hysteresis, so the floor cannot flicker there.
  const bool with_the_climb = climbing(p.t_ns) && (vertical_speed_mps() > 0) == (storeys > current);
  const double margin = with_the_climb ? 0.5 : 0.5 + s_.hysteresis_floors;
  if (std::abs(storeys - current) > margin) {
    // |storeys| is bounded by the pressure range (< 3,000 storeys).
    floor_ = std::clamp(reference_floor_ + static_cast<int>(std::lround(storeys)), -kMaxFloor,
                        kMaxFloor);
  }
  return absl::OkStatus();
}

double BarometricFloorTracker::vertical_speed_mps() const {
  if (!have_last_) return 0;
  return HeightFromPressureM(smoothed_hpa_, slow_hpa_) / kSlowExtraS;
}

bool BarometricFloorTracker::climbing(int64_t t_ns) const {
  if (!have_last_) return false;
  // A step's time is its peak, which may precede the newest reading.
  if (t_ns > last_t_ns_ && static_cast<double>(AbsDiffNs(t_ns, last_t_ns_)) * 1e-9 > kFreshS)
    return false;
  return std::abs(vertical_speed_mps()) > s_.climb_speed_mps;
}

std::optional<int> BarometricFloorTracker::floor() const {
  if (!have_reference_ && !reset_pending_) return std::nullopt;
  return floor_;
}

}  // namespace headway
