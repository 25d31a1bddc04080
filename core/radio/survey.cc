#include "core/radio/survey.h"

#include <algorithm>
#include <cmath>

#include "core/io/ilc_reader.h"

namespace headway::radio {

bool IsWifiScan(const BeaconScan& scan) {
  return !scan.observations.empty() && scan.observations.front().kind == BeaconKind::kWifi;
}

bool IsBleScan(const BeaconScan& scan) {
  return !scan.observations.empty() && scan.observations.front().kind == BeaconKind::kBle;
}

std::optional<BeaconScan> BleWindow::Add(const BeaconScan& scan) {
  if (latest_ns_ != INT64_MIN && scan.t_ns < latest_ns_) {
    readings_.clear();
    opened_ns_ = INT64_MIN;
  }
  latest_ns_ = scan.t_ns;
  // Readings further back than the window go; with none left, the window
  // opens again at this scan.
  readings_.erase(std::remove_if(readings_.begin(), readings_.end(),
                                 [&](const Reading& r) {
                                   return AbsDiffNs(r.t_ns, scan.t_ns) >
                                          static_cast<uint64_t>(window_ns_);
                                 }),
                  readings_.end());
  if (readings_.empty()) opened_ns_ = INT64_MIN;
  for (const BeaconObservation& o : scan.observations) {
    if (o.kind != BeaconKind::kBle || !std::isfinite(o.rssi_dbm)) continue;
    const int64_t seen = o.t_ns != 0 ? o.t_ns : scan.t_ns;
    // A reading from further than the window from the scan's time (a
    // cached one, another clock) does not belong to it. Unsigned: any two
    // int64 times differ by less than 2^64.
    if (AbsDiffNs(seen, scan.t_ns) > static_cast<uint64_t>(window_ns_)) continue;
    auto it = std::find_if(readings_.begin(), readings_.end(),
                           [&](const Reading& r) { return r.id == o.id; });
    if (it == readings_.end()) {
      if (readings_.size() >= kMaxReadings) {
        readings_.erase(
            std::min_element(readings_.begin(), readings_.end(),
                             [](const Reading& a, const Reading& b) { return a.t_ns < b.t_ns; }));
      }
      readings_.push_back({o.id, o.rssi_dbm, o.tx_power_dbm, seen});
    } else if (seen >= it->t_ns) {
      *it = {o.id, o.rssi_dbm, o.tx_power_dbm, seen};
    }
  }
  if (readings_.empty()) return std::nullopt;
  if (opened_ns_ == INT64_MIN) opened_ns_ = scan.t_ns;
  if (AbsDiffNs(scan.t_ns, opened_ns_) < static_cast<uint64_t>(window_ns_)) return std::nullopt;
  BeaconScan out;
  out.t_ns = scan.t_ns;
  for (Reading& r : readings_) {
    BeaconObservation o;
    o.kind = BeaconKind::kBle;
    o.id = std::move(r.id);
    o.rssi_dbm = r.rssi_dbm;
    o.tx_power_dbm = r.tx_power_dbm;
    o.t_ns = r.t_ns;
    out.observations.push_back(std::move(o));
  }
  readings_.clear();
  opened_ns_ = INT64_MIN;
  return out;
}

absl::Status ForEachScan(SensorSource* source, const std::function<void(BeaconScan*)>& fn) {
  SensorEvent e;
  while (true) {
    absl::StatusOr<bool> got = source->Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) return absl::OkStatus();
    if (auto* scan = std::get_if<BeaconScan>(&e)) fn(scan);
  }
}

absl::StatusOr<Survey> ReadIlcSurvey(const std::string& trace_path, double ble_window_s,
                                     bool wifi) {
  BleWindow ble(ble_window_s > 0 ? ble_window_s : 1.0);
  absl::StatusOr<std::vector<io::IlcWaypoint>> wps = io::ReadIlcWaypoints(trace_path);
  if (!wps.ok()) return wps.status();
  Survey survey;
  for (const io::IlcWaypoint& w : *wps) survey.walk.push_back({w.t_ns, {w.x_m, w.y_m}});
  absl::StatusOr<std::unique_ptr<io::IlcReader>> reader = io::IlcReader::Open(trace_path);
  if (!reader.ok()) return reader.status();
  absl::Status st = ForEachScan(reader->get(), [&](BeaconScan* scan) {
    if (IsWifiScan(*scan)) {
      if (wifi) survey.scans.push_back(std::move(*scan));
    } else if (ble_window_s > 0 && IsBleScan(*scan)) {
      if (std::optional<BeaconScan> w = ble.Add(*scan)) survey.scans.push_back(std::move(*w));
    }
  });
  if (!st.ok()) return st;
  return survey;
}

void AddSurvey(const Survey& survey, int source, RadioMap* map) {
  for (const BeaconScan& scan : survey.scans) {
    std::optional<Eigen::Vector2d> at = PlaceAt(survey.walk, scan.t_ns);
    if (!at) continue;
    map->Add(scan, *at, FloorAt(survey.walk, scan.t_ns), source);
  }
}

}  // namespace headway::radio
