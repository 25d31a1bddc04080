#include "core/io/ipin_reader.h"

#include <fstream>

#include <algorithm>
#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace headway::io {
namespace {

bool ParseDoubles(const std::vector<absl::string_view>& f, size_t first, size_t n, double* out) {
  if (f.size() < first + n) return false;
  for (size_t i = 0; i < n; ++i) {
    if (!ParseFiniteDouble(f[first + i], &out[i])) return false;
  }
  return true;
}

}  // namespace

absl::StatusOr<std::unique_ptr<IpinReader>> IpinReader::Open(const std::string& path) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  return std::unique_ptr<IpinReader>(new IpinReader(*std::move(lines)));
}

absl::Status IpinReader::SensorTime(const std::string& type,
                                    const std::vector<absl::string_view>& f, int64_t* t_ns) {
  int64_t app_ns, sensor_ns;
  if (f.size() < 3 || !ParseSecondsToNs(f[1], &app_ns) || !ParseSecondsToNs(f[2], &sensor_ns)) {
    return lines_->Error(absl::StrCat(type, ": bad AppTimestamp/SensorTimestamp"));
  }
  auto [it, inserted] = offset_ns_.emplace(type, app_ns - sensor_ns);
  *t_ns = sensor_ns + it->second;
  return absl::OkStatus();
}

absl::Status IpinReader::ParseLine(absl::string_view line, bool* produced, SensorEvent* event) {
  *produced = false;
  const std::vector<absl::string_view> f = SplitFields(line, ";");
  const std::string type(absl::StripAsciiWhitespace(f[0]));
  if (type.size() != 4 || !std::all_of(type.begin(), type.end(), [](char c) {
        return (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9');
      })) {
    return lines_->Error(absl::StrCat("bad record type '", f[0].substr(0, 16), "'"));
  }
  ++stats_.lines_by_type[type];
  double v[6];
  if (type == "ACCE" || type == "GYRO" || type == "MAGN") {
    int64_t t_ns;
    if (absl::Status s = SensorTime(type, f, &t_ns); !s.ok()) return s;
    if (!ParseDoubles(f, 3, 3, v)) return lines_->Error(absl::StrCat(type, ": expected x;y;z"));
    ImuSample s;
    s.t_ns = t_ns;
    const Eigen::Vector3d vec(v[0], v[1], v[2]);
    if (type == "ACCE") {
      s.accel_mps2 = vec;
      s.has_accel = true;
    } else if (type == "GYRO") {
      s.gyro_radps = vec;
      s.has_gyro = true;
    } else {
      s.mag_ut = vec;
      s.has_mag = true;
    }
    *event = s;
    *produced = true;
  } else if (type == "PRES") {
    int64_t t_ns;
    if (absl::Status s = SensorTime(type, f, &t_ns); !s.ok()) return s;
    if (!ParseDoubles(f, 3, 1, v) || v[0] <= 0) return lines_->Error("PRES: expected mbar > 0");
    *event = PressureSample{t_ns, v[0]};
    *produced = true;
  } else if (type == "AHRS") {
    int64_t t_ns;
    if (absl::Status s = SensorTime(type, f, &t_ns); !s.ok()) return s;
    // Pitch, roll, yaw (deg), then the rotation vector's x, y, z.
    if (!ParseDoubles(f, 6, 3, v)) return lines_->Error("AHRS: expected rotation vector x;y;z");
    const double n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if (n2 > 1.0 + 1e-3) return lines_->Error("AHRS: |rotation vector| > 1");
    RotationVectorSample r;
    r.t_ns = t_ns;
    r.device_to_enu = Eigen::Quaterniond(std::sqrt(std::max(0.0, 1.0 - n2)), v[0], v[1], v[2]);
    r.device_to_enu.normalize();
    *event = r;
    *produced = true;
  } else if (type == "BLE4" || type == "WIFI") {
    int64_t t_ns;
    if (f.size() < 2 || !ParseSecondsToNs(f[1], &t_ns)) {
      return lines_->Error(absl::StrCat(type, ": bad AppTimestamp"));
    }
    BeaconObservation obs;
    obs.t_ns = t_ns;
    if (type == "BLE4") {
      obs.kind = BeaconKind::kBle;
      const absl::string_view proto = f.size() > 2 ? f[2] : "";
      if (proto == "iBeacon") {
        // iBeacon;MAC;RSSI;Power;Major;Minor;UUID
        if (!ParseDoubles(f, 4, 2, v)) return lines_->Error("BLE4 iBeacon: expected rssi;power");
        obs.rssi_dbm = v[0];
        obs.tx_power_dbm = v[1];
        obs.id = f.size() >= 9 && !f[8].empty() ? absl::StrCat(f[8], ":", f[6], ":", f[7])
                                                : std::string(f[3]);
      } else if (proto == "Eddystone") {
        if (!ParseDoubles(f, 4, 1, v) || f.size() < 6) {
          return lines_->Error("BLE4 Eddystone: expected MAC;rssi;instanceID");
        }
        obs.rssi_dbm = v[0];
        obs.id = std::string(f[5]);
      } else {
        // Early app versions: MajorID;MinorID;RSS.
        if (!ParseDoubles(f, 4, 1, v) || f.size() < 5) {
          return lines_->Error("BLE4: expected MajorID;MinorID;RSS");
        }
        obs.rssi_dbm = v[0];
        obs.id = absl::StrCat(f[2], ":", f[3]);
      }
    } else {
      obs.kind = BeaconKind::kWifi;
      // SensorTimestamp;SSID;BSSID;[Frequency;]RSS
      const bool with_freq = f.size() >= 7 && !f[6].empty();
      if (f.size() < 6 || !ParseDoubles(f, with_freq ? 6 : 5, 1, v)) {
        return lines_->Error("WIFI: expected SSID;BSSID;[Frequency;]RSS");
      }
      obs.rssi_dbm = v[0];
      obs.id = std::string(f[4]);
    }
    if (obs.rssi_dbm > 20 || obs.rssi_dbm < -200) return lines_->Error("RSSI out of range");
    BeaconScan scan;
    scan.t_ns = t_ns;
    scan.observations.push_back(std::move(obs));
    *event = std::move(scan);
    *produced = true;
  }
  return absl::OkStatus();
}

absl::StatusOr<bool> IpinReader::Next(SensorEvent* event) {
  if (after_wifi_) {
    *event = *std::move(after_wifi_);
    after_wifi_.reset();
    return true;
  }
  while (true) {
    absl::string_view line;
    absl::StatusOr<bool> got = lines_->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) {
      if (!wifi_) return false;
      *event = *std::move(wifi_);
      wifi_.reset();
      return true;
    }
    if (absl::StripAsciiWhitespace(line).empty()) continue;
    if (line[0] == '%') {
      ++stats_.comment_lines;
      continue;
    }
    bool produced;
    SensorEvent parsed;
    absl::Status s = ParseLine(line, &produced, &parsed);
    if (!s.ok()) return s;
    if (!produced) continue;
    auto* scan = std::get_if<BeaconScan>(&parsed);
    const bool wifi = scan != nullptr && scan->observations[0].kind == BeaconKind::kWifi;
    if (wifi && wifi_ && wifi_->t_ns == scan->t_ns) {
      wifi_->observations.push_back(std::move(scan->observations[0]));
      continue;
    }
    if (wifi) {
      std::optional<BeaconScan> done = std::move(wifi_);
      wifi_ = std::move(*scan);
      if (!done) continue;
      *event = *std::move(done);
      return true;
    }
    if (wifi_) {
      *event = *std::move(wifi_);
      wifi_.reset();
      after_wifi_ = std::move(parsed);
      return true;
    }
    *event = std::move(parsed);
    return true;
  }
}

absl::StatusOr<std::vector<IpinLandmark>> ReadIpinLandmarks(const std::string& path) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::vector<IpinLandmark> out;
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (line.substr(0, 5) != "POSI;") continue;
    std::vector<absl::string_view> f = SplitFields(line, ";");
    IpinLandmark m;
    int64_t counter = static_cast<int64_t>(out.size()) + 1, floor = 0, building = 0;
    // The competition's annex writes POSI without the Counter; the files
    // have it. Six fields: no counter (landmarks numbered in file order).
    const bool with_counter = f.size() >= 7;
    if (f.size() == 6) f.insert(f.begin() + 2, absl::string_view());
    if (f.size() < 7 || !ParseSecondsToNs(f[1], &m.t_ns) ||
        (with_counter && !ParseInt64(f[2], &counter)) || !ParseFiniteDouble(f[3], &m.lat_deg) ||
        !ParseFiniteDouble(f[4], &m.lon_deg) || !ParseInt64(f[5], &floor) ||
        !ParseInt64(f[6], &building) || std::abs(m.lat_deg) > 90 || std::abs(m.lon_deg) > 180) {
      return (*lines)->Error(
          "POSI: expected Timestamp;Counter;Lat;Lon;Floor;Building (or without the Counter)");
    }
    m.counter = static_cast<int>(counter);
    m.floor = static_cast<int>(floor);
    m.building = static_cast<int>(building);
    out.push_back(m);
  }
  std::stable_sort(out.begin(), out.end(),
                   [](const IpinLandmark& a, const IpinLandmark& b) { return a.t_ns < b.t_ns; });
  return out;
}

bool LooksLikeIpinLogfile(const std::string& path) {
  // The first 64 KiB (the app's header is ~4 KiB): a file without newlines
  // must not be read whole.
  std::ifstream in(path, std::ios::binary);
  std::string head(64 * 1024, '\0');
  in.read(head.data(), static_cast<std::streamsize>(head.size()));
  head.resize(static_cast<size_t>(in.gcount()));
  size_t start = 0;
  for (int i = 0; i < 200 && start < head.size(); ++i) {
    const absl::string_view line = absl::string_view(head).substr(start);
    for (const char* tag : {"ACCE;", "GYRO;", "MAGN;", "PRES;", "POSI;", "WIFI;", "BLE4;"}) {
      if (absl::StartsWith(line, tag)) return true;
    }
    const size_t nl = head.find('\n', start);
    if (nl == std::string::npos) break;
    start = nl + 1;
  }
  return false;
}

}  // namespace headway::io
