#include "core/radio/ipin_survey.h"

#include <algorithm>
#include <filesystem>

#include "absl/strings/ascii.h"

namespace headway::radio {

namespace fs = std::filesystem;

std::vector<SurveyPoint> IpinWalk(const std::vector<io::IpinLandmark>& marks,
                                  const map::LocalTangentPlane& frame) {
  std::vector<SurveyPoint> walk;
  for (const io::IpinLandmark& m : marks)
    walk.push_back({m.t_ns, frame.ToLocal(m.lat_deg, m.lon_deg), m.floor});
  return walk;
}

absl::StatusOr<IpinSurvey> ReadIpinSurvey(const std::string& logfile,
                                          const std::vector<io::IpinLandmark>& marks,
                                          const map::LocalTangentPlane& frame) {
  IpinSurvey out;
  out.wifi.walk = IpinWalk(marks, frame);
  absl::StatusOr<std::unique_ptr<io::IpinReader>> reader = io::IpinReader::Open(logfile);
  if (!reader.ok()) return reader.status();
  absl::Status st = ForEachScan(reader->get(), [&](BeaconScan* scan) {
    if (IsWifiScan(*scan)) {
      out.wifi.scans.push_back(std::move(*scan));
      return;
    }
    const std::optional<Eigen::Vector2d> at = PlaceAt(out.wifi.walk, scan->t_ns);
    if (!at) return;
    for (const BeaconObservation& o : scan->observations) {
      if (o.kind == BeaconKind::kBle) out.ble.push_back({o.id, *at, o.rssi_dbm});
    }
  });
  if (!st.ok()) return st;
  return out;
}

std::string FindIpinBeaconSites(const std::string& dir) {
  std::vector<fs::path> found;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->is_regular_file(ec) &&
        absl::AsciiStrToLower(it->path().filename().string()) == "ble_locations.csv")
      found.push_back(it->path());
  }
  std::sort(found.begin(), found.end());
  return found.empty() ? "" : found.front().string();
}

absl::StatusOr<IpinBeaconCalibration> CalibrateIpinBeacons(
    const std::string& dir, std::optional<std::pair<double, double>> origin_deg,
    std::string sites_path) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return absl::NotFoundError(dir + ": not a directory");
  std::vector<fs::path> logs;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->is_regular_file(ec) && it->path().extension() == ".txt" &&
        io::LooksLikeIpinLogfile(it->path().string()))
      logs.push_back(it->path());
  }
  std::sort(logs.begin(), logs.end());
  if (logs.empty())
    return absl::NotFoundError(dir + ": no IPIN logfiles (*.txt with ACCE;/GYRO;/POSI; lines)");
  std::vector<std::vector<io::IpinLandmark>> marks;
  for (const fs::path& f : logs) {
    absl::StatusOr<std::vector<io::IpinLandmark>> m = io::ReadIpinLandmarks(f.string());
    if (!m.ok()) return m.status();
    if (!origin_deg && !m->empty()) origin_deg.emplace(m->front().lat_deg, m->front().lon_deg);
    marks.push_back(*std::move(m));
  }
  if (!origin_deg) return absl::NotFoundError(dir + ": no landmarks (POSI lines) in any logfile");
  std::string error;
  if (!map::LocalTangentPlane::IsValidOrigin(origin_deg->first, origin_deg->second, &error))
    return absl::InvalidArgumentError("origin: " + error);
  const map::LocalTangentPlane frame(origin_deg->first, origin_deg->second);
  IpinBeaconCalibration out;
  out.origin_lat_deg = origin_deg->first;
  out.origin_lon_deg = origin_deg->second;
  out.sites_path = sites_path.empty() ? FindIpinBeaconSites(dir) : sites_path;
  if (out.sites_path.empty())
    return absl::NotFoundError(dir + ": no BLE_Locations.csv (the beacons' listed positions)");
  absl::StatusOr<std::vector<BeaconSite>> sites = ReadIpinBeaconSites(out.sites_path, frame);
  if (!sites.ok()) return sites.status();
  out.sites = *std::move(sites);
  std::vector<BeaconReading> readings;
  for (size_t i = 0; i < logs.size(); ++i) {
    if (marks[i].size() < 2) continue;
    absl::StatusOr<IpinSurvey> survey = ReadIpinSurvey(logs[i].string(), marks[i], frame);
    if (!survey.ok()) return survey.status();
    ++out.logfiles;
    readings.insert(readings.end(), survey->ble.begin(), survey->ble.end());
  }
  out.readings = readings.size();
  out.beacons = FitBeacons(readings, out.sites);
  return out;
}

}  // namespace headway::radio
