// The floor from the barometer: height relative to where the walker was on
// a known floor, from the change of pressure (hypsometric formula), in
// storeys. Floors change when the height has moved more than half a
// storey plus a hysteresis, so the pressure's noise and slow weather drift
// (~1 hPa, ~8 m, per day; ~0.03 hPa, ~0.3 m, in ten minutes) do not make
// the floor flicker. Phones' barometers: noise ~0.01-0.05 hPa, so a
// storey (~0.4 hPa) is well resolved.
#ifndef HEADWAY_CORE_PEDESTRIAN_BAROMETRIC_FLOOR_H_
#define HEADWAY_CORE_PEDESTRIAN_BAROMETRIC_FLOOR_H_

#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/status.h"
#include "core/types.h"

namespace headway {

struct BarometricFloorSettings {
  // Storey height, m: a typical building's (3-4 m); a venue's own value
  // belongs in its map.
  double floor_height_m = 3.5;
  // Beyond half a storey, this share of a storey more before the floor
  // changes.
  double hysteresis_floors = 0.15;
  // Low-pass time constant of the pressure, s.
  double smoothing_s = 1.0;
  bool IsValid(std::string* error) const;
};

class BarometricFloorTracker {
 public:
  explicit BarometricFloorTracker(const BarometricFloorSettings& settings = {});

  // The walker is on `floor` now: the next pressure becomes its reference.
  void Reset(int floor);
  // A reading. Refuses pressures no phone reports indoors (outside
  // 300-1100 hPa, or not finite) and readings not after the previous one;
  // a refused reading changes nothing.
  absl::Status Update(const PressureSample& sample);

  // The floor, once Reset and a reading have given it a reference.
  std::optional<int> floor() const;
  // Height above the reference floor's, m (0 before a reference).
  double height_m() const { return height_m_; }

 private:
  BarometricFloorSettings s_;
  bool reset_pending_ = false, have_reference_ = false;
  int reference_floor_ = 0, floor_ = 0;
  double reference_hpa_ = 0, smoothed_hpa_ = 0, height_m_ = 0;
  int64_t last_t_ns_ = 0;
  bool have_last_ = false;
};

// Height of `hpa` above `reference_hpa`, m (the international barometric
// formula's ratio form: the reference's own altitude cancels).
double HeightFromPressureM(double hpa, double reference_hpa);

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_BAROMETRIC_FLOOR_H_
