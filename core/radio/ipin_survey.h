// IPIN logfiles as radio surveys: a trial walks straight between its
// landmarks (POSI lines), so each scan is placed by interpolation between
// them, in a local metric frame (map::LocalTangentPlane).
#ifndef HEADWAY_CORE_RADIO_IPIN_SURVEY_H_
#define HEADWAY_CORE_RADIO_IPIN_SURVEY_H_

#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "core/io/ipin_reader.h"
#include "core/map/geo.h"
#include "core/radio/beacon_model.h"
#include "core/radio/survey.h"

namespace headway::radio {

// The landmarks as a survey walk (their floors included).
std::vector<SurveyPoint> IpinWalk(const std::vector<io::IpinLandmark>& marks,
                                  const map::LocalTangentPlane& frame);

// A trial's Wi-Fi scans on its landmark walk, and its BLE readings where
// the walk puts the walker. `marks`: the file's landmarks, already read.
struct IpinSurvey {
  Survey wifi;
  std::vector<BeaconReading> ble;
};
absl::StatusOr<IpinSurvey> ReadIpinSurvey(const std::string& logfile,
                                          const std::vector<io::IpinLandmark>& marks,
                                          const map::LocalTangentPlane& frame);

// A folder in IPIN's published layout: every *.txt below it that is a
// logfile (sorted), with its landmarks, and the other *.txt files
// (relative paths: READMEs, notes). The origin of the folder's local frame
// is the first logfile's first landmark (none without landmarks).
struct IpinFolder {
  std::vector<std::string> logs;
  std::vector<std::vector<io::IpinLandmark>> marks;  // per log
  std::vector<std::string> skipped;                  // *.txt that are not logfiles
  // Logfiles whose landmarks cannot be read: the file and why (file:line).
  std::vector<std::pair<std::string, absl::Status>> unreadable;
  std::optional<std::pair<double, double>> origin_deg;  // lat, lon
};
absl::StatusOr<IpinFolder> ReadIpinFolder(const std::string& dir);

// The first file named BLE_Locations.csv (any case) below dir, or "".
std::string FindIpinBeaconSites(const std::string& dir);

// A venue's BLE beacons calibrated from IPIN survey logfiles: every IPIN
// logfile below `dir` with two or more landmarks gives its BLE readings on
// its landmark walk, and FitBeacons pairs the listed sites (`sites_path`,
// default the BLE_Locations.csv below dir) with transmitters and fits
// their models. Positions are east-north metres from the origin (default:
// the first logfile's first landmark, the ipin suite's frame).
struct IpinBeaconCalibration {
  std::vector<FittedBeacon> beacons;
  std::vector<BeaconSite> sites;
  int logfiles = 0;     // with two or more landmarks
  size_t readings = 0;  // BLE readings placed on the walks
  double origin_lat_deg = 0, origin_lon_deg = 0;
  std::string sites_path;
};
absl::StatusOr<IpinBeaconCalibration> CalibrateIpinBeacons(
    const std::string& dir, std::optional<std::pair<double, double>> origin_deg = std::nullopt,
    std::string sites_path = "");

}  // namespace headway::radio

#endif  // HEADWAY_CORE_RADIO_IPIN_SURVEY_H_
