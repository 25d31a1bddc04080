// BLE beacons with known positions, calibrated from a survey: each
// transmitter heard on the survey walks gets a log-distance model
// (RSSI = P_1m - 10 n log10(d), d the slant range) fitted to its readings, and, where the
// venue lists positions without saying which transmitter sits where (IPIN
// 2023 names them BLE1..BLE6, the air carries UUID:major:minor), the listed
// position that explains its readings best.
#ifndef HEADWAY_CORE_RADIO_BEACON_MODEL_H_
#define HEADWAY_CORE_RADIO_BEACON_MODEL_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "core/map/floor_map.h"
#include "core/map/geo.h"
#include "core/types.h"

namespace headway::radio {

// One reading of one transmitter where the survey puts the walker.
struct BeaconReading {
  std::string id;  // as heard: "UUID:major:minor"
  Eigen::Vector2d xy_m;
  double rssi_dbm;
  int floor = 0;  // the walker's
};

// A listed beacon position.
struct BeaconSite {
  std::string name;
  Eigen::Vector2d xy_m;
  int floor = 0;
};

struct BeaconModelSettings {
  int min_readings = 20;                        // fewer: the transmitter is left out
  double min_exponent = 1.5, max_exponent = 5;  // path-loss exponent bounds
  double min_distance_m = 1;                    // closer readings count as at this distance
  // Between floors, m: a reading on another floor than the site's is that
  // much farther per floor (slant ranges, as the fixes take them).
  double floor_height_m = kDefaultStoreyHeightM;
  bool IsValid(std::string* error) const;
};

struct FittedBeacon {
  map::MapBeacon beacon;  // id = the transmitter, at its site, with its model
  std::string site;
  int readings = 0;
  double rms_db = 0;  // residual of the fit
};

// Pairs transmitters and sites one to one, and fits each pair's model. A
// pair costs its squared residual minus a constant-RSSI model's, over the
// transmitter's readings; a transmitter pairs only where the site explains
// at least 10 % of its readings' variance; the pairing minimises the total
// (exhaustive up to 8 x 8, greedy beyond). Invalid settings pair nothing.
std::vector<FittedBeacon> FitBeacons(const std::vector<BeaconReading>& readings,
                                     const std::vector<BeaconSite>& sites,
                                     const BeaconModelSettings& settings = {});

// IPIN's BLE_Locations.csv: "bleID,Lat,Lon,floor" (quotes allowed), in the
// local frame. Errors name file:line.
absl::StatusOr<std::vector<BeaconSite>> ReadIpinBeaconSites(const std::string& path,
                                                            const map::LocalTangentPlane& frame);

}  // namespace headway::radio

#endif  // HEADWAY_CORE_RADIO_BEACON_MODEL_H_
