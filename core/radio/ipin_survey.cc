#include "core/radio/ipin_survey.h"

#include <algorithm>
#include <filesystem>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "core/io/files.h"
#include "core/radio/radio_map.h"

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
      if (o.kind == BeaconKind::kBle)
        out.ble.push_back({o.id, *at, o.rssi_dbm, FloorAt(out.wifi.walk, scan->t_ns)});
    }
  });
  if (!st.ok()) return st;
  return out;
}

std::string FindIpinBeaconSites(const std::string& dir) {
  absl::StatusOr<std::vector<fs::path>> found = io::FilesBelow(dir, [](const fs::path& p) {
    return absl::AsciiStrToLower(p.filename().string()) == "ble_locations.csv";
  });
  return found.ok() && !found->empty() ? found->front().string() : "";
}

absl::StatusOr<IpinFolder> ReadIpinFolder(const std::string& dir) {
  absl::StatusOr<std::vector<fs::path>> candidates =
      io::FilesBelow(dir, [](const fs::path& p) { return p.extension() == ".txt"; });
  if (!candidates.ok()) return candidates.status();
  IpinFolder out;
  for (const fs::path& file : *candidates) {
    if (!io::LooksLikeIpinLogfile(file.string())) {
      out.skipped.push_back(file.lexically_relative(dir).string());
      continue;
    }
    absl::StatusOr<std::vector<io::IpinLandmark>> marks = io::ReadIpinLandmarks(file.string());
    if (!marks.ok()) {
      out.unreadable.emplace_back(file.string(), marks.status());
      continue;
    }
    if (!out.origin_deg && !marks->empty()) {
      std::string error;
      if (!map::LocalTangentPlane::IsValidOrigin(marks->front().lat_deg, marks->front().lon_deg,
                                                 &error))
        return absl::InvalidArgumentError(absl::StrCat(file.string(), ": first landmark: ", error));
      out.origin_deg.emplace(marks->front().lat_deg, marks->front().lon_deg);
    }
    out.logs.push_back(file.string());
    out.marks.push_back(*std::move(marks));
  }
  if (out.logs.empty() && !out.unreadable.empty()) return out.unreadable.front().second;
  if (out.logs.empty())
    return absl::NotFoundError(
        absl::StrCat(dir, ": no IPIN logfiles (*.txt with ACCE;/GYRO;/POSI; lines)"));
  return out;
}

absl::StatusOr<IpinBeaconCalibration> CalibrateIpinBeacons(
    const std::string& dir, std::optional<std::pair<double, double>> origin_deg,
    std::string sites_path) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return absl::NotFoundError(dir + ": not a directory");
  absl::StatusOr<IpinFolder> folder = ReadIpinFolder(dir);
  if (!folder.ok()) return folder.status();
  // The suite skips a damaged logfile and lists it; a calibration written
  // into a map must not quietly lose one of its walks.
  if (!folder->unreadable.empty()) return folder->unreadable.front().second;
  if (!origin_deg) origin_deg = folder->origin_deg;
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
  for (size_t i = 0; i < folder->logs.size(); ++i) {
    if (folder->marks[i].size() < 2) continue;
    absl::StatusOr<IpinSurvey> survey = ReadIpinSurvey(folder->logs[i], folder->marks[i], frame);
    if (!survey.ok()) return survey.status();
    ++out.logfiles;
    readings.insert(readings.end(), survey->ble.begin(), survey->ble.end());
  }
  out.readings = readings.size();
  out.beacons = FitBeacons(readings, out.sites);
  return out;
}

}  // namespace headway::radio
