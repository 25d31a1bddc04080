// A position fix from a raw beacon scan (RSSI per beacon id) and the
// beacon positions a map lists.
//
// Method: each RSSI becomes a range through the log-distance path-loss
// model, d = 10^((P_1m - RSSI) / (10 n)); the position minimises the
// weighted squared range residuals (Gauss-Newton, from the weighted
// centroid). Shadowing is log-normal, so a range's error grows with the
// range itself: sigma_d = d * ln(10) / (10 n) * sigma_shadow, and near
// beacons count more. Weighted least squares beats the centroid when the
// walker is not inside the beacons' hull (the centroid is pulled towards
// it); with fewer than three usable beacons, a diverging or ill-posed solve
// (beacons nearly on a line), or one less certain than max_range_m, the
// weighted centroid (weights 1/d^2) is returned instead.
//
// The range is a slant range: a beacon on another floor than the walker's
// (floor_height_m per floor) is at least that far below or above. Its
// horizontal range is sqrt(d^2 - dz^2), and its uncertainty grows as that
// leaves less of d (a beacon straight below says little about where on the
// floor above the walker is: in the centroid and its accuracy it counts as
// within d of the walker, not on it). The fix is on the walker's floor.
#ifndef HEADWAY_CORE_FILTER_BEACON_FIX_H_
#define HEADWAY_CORE_FILTER_BEACON_FIX_H_

#include <optional>
#include <string>
#include <vector>

#include "core/io/sensor_stream.h"
#include "core/map/floor_map.h"
#include "core/types.h"

namespace headway::filter {

struct BeaconFixSettings {
  double shadowing_db = 4.0;    // log-normal shadowing, 1-sigma
  double max_range_m = 40.0;    // farther ranges are ignored
  int min_beacons = 1;          // fewer known beacons: no fix
  double min_accuracy_m = 1.0;  // floor of the reported accuracy
  // Vertical distance between floors, m (0: all ranges horizontal).
  double floor_height_m = kDefaultStoreyHeightM;
  bool IsValid(std::string* error) const;
};

// `floor`: the walker's floor.
std::optional<BeaconFix> FixFromScan(const BeaconScan& scan,
                                     const std::vector<map::MapBeacon>& beacons, int floor,
                                     const BeaconFixSettings& settings = {});

}  // namespace headway::filter

#endif  // HEADWAY_CORE_FILTER_BEACON_FIX_H_
