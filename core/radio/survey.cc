#include "core/radio/survey.h"

#include "core/io/ilc_reader.h"

namespace headway::radio {

bool IsWifiScan(const BeaconScan& scan) {
  return !scan.observations.empty() && scan.observations.front().kind == BeaconKind::kWifi;
}

absl::StatusOr<Survey> ReadIlcSurvey(const std::string& trace_path) {
  absl::StatusOr<std::vector<io::IlcWaypoint>> wps = io::ReadIlcWaypoints(trace_path);
  if (!wps.ok()) return wps.status();
  Survey survey;
  for (const io::IlcWaypoint& w : *wps) survey.walk.push_back({w.t_ns, {w.x_m, w.y_m}});
  absl::StatusOr<std::unique_ptr<io::IlcReader>> reader = io::IlcReader::Open(trace_path);
  if (!reader.ok()) return reader.status();
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = (*reader)->Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (auto* scan = std::get_if<BeaconScan>(&e); scan && IsWifiScan(*scan))
      survey.scans.push_back(std::move(*scan));
  }
  return survey;
}

void AddSurvey(const Survey& survey, RadioMap* map) {
  for (const BeaconScan& scan : survey.scans) {
    std::optional<Eigen::Vector2d> at = PlaceAt(survey.walk, scan.t_ns);
    if (!at) continue;
    map->Add(scan, *at, FloorAt(survey.walk, scan.t_ns));
  }
}

}  // namespace headway::radio
