// The floor from the barometer: height relative to where the walker was on
// a known floor, from the change of pressure (hypsometric formula), in
// storeys. Floors change when the height has moved more than half a
// storey plus a hysteresis, so the pressure's noise and slow weather drift
// (~1 hPa, ~8 m, per day; ~0.03 hPa, ~0.3 m, in ten minutes) do not make
// the floor flicker. While climbing, a change the way of the climb needs
// only half a storey: real storeys are not all floor_height_m, and a low
// one must still count on the stairs. Phones' barometers: noise ~0.01-0.05
// hPa, so a storey (~0.4 hPa) is well resolved.
#ifndef HEADWAY_CORE_PEDESTRIAN_BAROMETRIC_FLOOR_H_
#define HEADWAY_CORE_PEDESTRIAN_BAROMETRIC_FLOOR_H_

#include <cmath>
#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/status.h"
#include "core/types.h"

namespace headway {

struct BarometricFloorSettings {
  // Storey height, m: a typical building's (3-4 m); a venue's own value
  // belongs in its map.
  double floor_height_m = kDefaultStoreyHeightM;
  // Beyond half a storey, this share of a storey more before the floor
  // changes (none while climbing).
  double hysteresis_floors = 0.15;
  // Low-pass time constant of the pressure, s.
  double smoothing_s = 1.0;
  // Climbing (stairs, ramps, escalators) while the height changes faster
  // than this, m/s: a stair step rises ~0.17 m at 1.5-2 steps/s (~0.3
  // m/s); standing, the barometer's noise gives ~0.02 m/s.
  double climb_speed_mps = 0.12;
  bool IsValid(std::string* error) const;
};

class BarometricFloorTracker {
 public:
  explicit BarometricFloorTracker(const BarometricFloorSettings& settings = {});

  // The walker is on `floor` now: the next pressure becomes its reference.
  void Reset(int floor);
  // A reading. Refuses pressures no phone reports indoors (outside
  // 300-1100 hPa, or not finite) and readings not after the previous one;
  // a refused reading changes nothing. Check says whether Update would
  // accept a reading, after `after_t_ns` when given (a batch's earlier
  // one), without changing anything.
  absl::Status Update(const PressureSample& sample);
  absl::Status Check(const PressureSample& sample,
                     std::optional<int64_t> after_t_ns = std::nullopt) const;

  // The floor: the one Reset gave until readings move it; nullopt before
  // any Reset.
  std::optional<int> floor() const;
  // Height above the reference floor's, m (0 before a reference).
  double height_m() const { return height_m_; }
  // Vertical speed, m/s (up positive): the lag between a fast and a slow
  // average of the height, which for a steady climb is speed x their time
  // constants' difference.
  double vertical_speed_mps() const;
  // Climbing at t_ns: the vertical speed is fast, and a reading came within
  // the last kFreshS (a barometer that fell silent on the stairs must not
  // keep every later step short).
  static constexpr double kFreshS = 2.0;
  bool climbing(int64_t t_ns) const;

  template <typename Self, typename Archive>
  static void Serialize(Self& b, Archive& a) {
    a(b.reset_pending_, b.have_reference_, b.reference_floor_, b.floor_, b.reference_hpa_,
      b.smoothed_hpa_, b.slow_hpa_, b.height_m_, b.last_t_ns_, b.have_last_);
    if constexpr (Archive::kLoading) {
      auto plausible = [](double hpa) { return hpa >= 300 && hpa <= 1100; };
      a.Require((!b.have_reference_ || plausible(b.reference_hpa_)) &&
                (!b.have_last_ || (plausible(b.smoothed_hpa_) && plausible(b.slow_hpa_))) &&
                std::isfinite(b.height_m_) && b.floor_ >= -kMaxFloor && b.floor_ <= kMaxFloor &&
                b.reference_floor_ >= -kMaxFloor && b.reference_floor_ <= kMaxFloor);
    }
  }
  // Floors are numbered within +-kMaxFloor.
  static constexpr int kMaxFloor = 1000;

 private:
  BarometricFloorSettings s_;
  bool reset_pending_ = false, have_reference_ = false;
  int reference_floor_ = 0, floor_ = 0;
  double reference_hpa_ = 0, smoothed_hpa_ = 0, slow_hpa_ = 0, height_m_ = 0;
  int64_t last_t_ns_ = 0;
  bool have_last_ = false;
};

// Height of `hpa` above `reference_hpa`, m (the international barometric
// formula's ratio form: the reference's own altitude cancels).
double HeightFromPressureM(double hpa, double reference_hpa);

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_BAROMETRIC_FLOOR_H_
