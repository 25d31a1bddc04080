#include "core/io/ilc_reader.h"

#include <algorithm>
#include <array>
#include <filesystem>
#include <fstream>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

namespace headway::io {
namespace {

// Parses fields[first..first+n) as finite doubles.
bool ParseDoubles(const std::vector<absl::string_view>& fields, size_t first, size_t n,
                  double* out) {
  if (fields.size() < first + n) return false;
  for (size_t i = 0; i < n; ++i) {
    if (!ParseFiniteDouble(fields[first + i], &out[i])) return false;
  }
  return true;
}

// Pulls "key:value" pairs out of a '#' header line.
void ParseHeaderLine(absl::string_view line, IlcHeader* h) {
  for (absl::string_view field : SplitFields(line, "\t")) {
    const size_t colon = field.find(':');
    if (colon == absl::string_view::npos) continue;
    const absl::string_view key = field.substr(0, colon);
    const std::string value(field.substr(colon + 1));
    if (key == "startTime") {
      int64_t v;
      if (ParseInt64(value, &v)) h->start_time_ms = v;
    } else if (key == "SiteID") {
      h->site_id = value;
    } else if (key == "FloorName") {
      h->floor_name = value;
    } else if (key == "Brand") {
      h->brand = value;
    } else if (key == "Model") {
      h->model = value;
    }
  }
}

}  // namespace

absl::StatusOr<std::unique_ptr<IlcReader>> IlcReader::Open(const std::string& path,
                                                           IlcReaderOptions options) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  // A phone that logs only one of a sensor's two streams gets that one, not
  // none: which streams a trace logs shows in its first lines. Read ahead
  // until all four have shown up, at most 4 MiB (a pipe or other special
  // file is not looked ahead in).
  std::error_code ec;
  if (std::filesystem::is_regular_file(path, ec)) {
    constexpr size_t kChunkBytes = 64 << 10, kLookAheadBytes = 4 << 20;
    const std::array<absl::string_view, 4> types = {
        "\tTYPE_GYROSCOPE\t", "\tTYPE_GYROSCOPE_UNCALIBRATED\t", "\tTYPE_MAGNETIC_FIELD\t",
        "\tTYPE_MAGNETIC_FIELD_UNCALIBRATED\t"};
    std::array<bool, 4> seen = {};
    std::ifstream in(path, std::ios::binary);
    std::string window;  // the chunk, after the previous chunk's last line
    size_t read = 0;
    while (in && read < kLookAheadBytes && !(seen[0] && seen[1] && seen[2] && seen[3])) {
      const size_t kept = window.size();
      window.resize(kept + kChunkBytes);
      in.read(window.data() + kept, static_cast<std::streamsize>(kChunkBytes));
      const auto got = static_cast<size_t>(in.gcount());
      window.resize(kept + got);
      read += got;
      for (size_t k = 0; k < types.size(); ++k)
        seen[k] = seen[k] || absl::StrContains(window, types[k]);
      const size_t last_line = window.rfind('\n');
      window.erase(0, last_line == std::string::npos ? 0 : last_line + 1);
    }
    const bool gyro = seen[0], gyro_raw = seen[1], mag = seen[2], mag_raw = seen[3];
    const bool gyro_other = options.uncalibrated_gyro ? !gyro_raw && gyro : !gyro && gyro_raw;
    const bool mag_other = options.uncalibrated_mag ? !mag_raw && mag : !mag && mag_raw;
    if (mag_other && !options.other_mag_stream) {
      return absl::FailedPreconditionError(
          absl::StrCat(path, ": the trace logs no ",
                       options.uncalibrated_mag
                           ? "TYPE_MAGNETIC_FIELD_UNCALIBRATED (only TYPE_MAGNETIC_FIELD)"
                           : "TYPE_MAGNETIC_FIELD (only TYPE_MAGNETIC_FIELD_UNCALIBRATED)"));
    }
    if (gyro_other) options.uncalibrated_gyro = !options.uncalibrated_gyro;
    if (mag_other) options.uncalibrated_mag = !options.uncalibrated_mag;
  }
  return std::unique_ptr<IlcReader>(new IlcReader(*std::move(lines), options));
}

absl::Status IlcReader::ParseLine(absl::string_view line, bool* produced, SensorEvent* event) {
  *produced = false;
  const std::vector<absl::string_view> f = SplitFields(line, "\t");
  if (f.size() < 2) return lines_->Error("expected '<unix ms>\\t<TYPE>\\t...'");
  int64_t t_ms;
  if (!ParseInt64(f[0], &t_ms) || t_ms < 0 || t_ms > 9'000'000'000'000LL) {
    return lines_->Error(absl::StrCat("bad timestamp '", f[0], "'"));
  }
  const std::string type(f[1]);
  if (!absl::StartsWith(type, "TYPE_")) {
    return lines_->Error(absl::StrCat("bad record type '", type, "'"));
  }
  ++stats_.lines_by_type[type];
  const int64_t t_ns = t_ms * 1'000'000;
  double v[6];

  auto imu = [&](int which, size_t first) -> absl::Status {
    if (!ParseDoubles(f, 2 + first, 3, v)) {
      return lines_->Error(absl::StrCat(type, ": expected 3 finite numbers"));
    }
    ImuSample s;
    s.t_ns = t_ns;
    const Eigen::Vector3d vec(v[0], v[1], v[2]);
    if (which == 0) {
      s.accel_mps2 = vec;
      s.has_accel = true;
    } else if (which == 1) {
      s.gyro_radps = vec;
      s.has_gyro = true;
    } else {
      s.mag_ut = vec;
      s.has_mag = true;
    }
    *event = s;
    *produced = true;
    return absl::OkStatus();
  };

  if (type == "TYPE_ACCELEROMETER") return imu(0, 0);
  if (type == "TYPE_GYROSCOPE") return options_.uncalibrated_gyro ? absl::OkStatus() : imu(1, 0);
  if (type == "TYPE_GYROSCOPE_UNCALIBRATED") {
    return options_.uncalibrated_gyro ? imu(1, 0) : absl::OkStatus();
  }
  if (type == "TYPE_MAGNETIC_FIELD")
    return options_.uncalibrated_mag ? absl::OkStatus() : imu(2, 0);
  if (type == "TYPE_MAGNETIC_FIELD_UNCALIBRATED") {
    return options_.uncalibrated_mag ? imu(2, 0) : absl::OkStatus();
  }
  if (type == "TYPE_ACCELEROMETER_UNCALIBRATED") return absl::OkStatus();
  if (type == "TYPE_ROTATION_VECTOR") {
    if (!ParseDoubles(f, 2, 3, v)) return lines_->Error("ROTATION_VECTOR: expected x y z");
    const double n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if (n2 > 1.0 + 1e-3) return lines_->Error("ROTATION_VECTOR: |(x,y,z)| > 1");
    RotationVectorSample r;
    r.t_ns = t_ns;
    r.device_to_enu = Eigen::Quaterniond(std::sqrt(std::max(0.0, 1.0 - n2)), v[0], v[1], v[2]);
    r.device_to_enu.normalize();
    *event = r;
    *produced = true;
    return absl::OkStatus();
  }
  if (type == "TYPE_BEACON" || type == "TYPE_WIFI") {
    BeaconObservation obs;
    if (type == "TYPE_BEACON") {
      // UUID, major, minor, tx power, RSSI, distance, MAC, time.
      if (f.size() < 8 || !ParseDoubles(f, 5, 2, v)) {
        return lines_->Error("BEACON: expected uuid, major, minor, txpower, rssi, ...");
      }
      obs.kind = BeaconKind::kBle;
      // uuid:major:minor names an iBeacon, but the ILC venues give many
      // beacons one uuid and 0:0; the MAC (when the line has it) tells them
      // apart.
      obs.id = absl::StrCat(f[2], ":", f[3], ":", f[4]);
      if (f.size() >= 9 && !f[8].empty()) absl::StrAppend(&obs.id, "@", f[8]);
      obs.tx_power_dbm = v[0];
      obs.rssi_dbm = v[1];
      obs.t_ns = t_ns;
    } else {
      // SSID, BSSID, RSSI, frequency, last seen (unix ms).
      int64_t seen_ms;
      if (f.size() < 7 || !ParseDoubles(f, 4, 1, v) || !ParseInt64(f[6], &seen_ms)) {
        return lines_->Error("WIFI: expected ssid, bssid, rssi, frequency, last-seen ms");
      }
      obs.kind = BeaconKind::kWifi;
      obs.id = std::string(f[3]);
      obs.rssi_dbm = v[0];
      obs.t_ns = seen_ms * 1'000'000;
    }
    // Group consecutive lines of one kind and time into one scan.
    const BeaconKind kind = obs.kind;
    if (pending_scan_ && (pending_kind_ != kind || pending_scan_->t_ns != t_ns)) {
      *event = std::move(*pending_scan_);
      *produced = true;
      pending_scan_.reset();
    }
    if (!pending_scan_) {
      pending_scan_.emplace();
      pending_scan_->t_ns = t_ns;
      pending_kind_ = kind;
    }
    pending_scan_->observations.push_back(std::move(obs));
    return absl::OkStatus();
  }
  if (type == "TYPE_WAYPOINT") {
    if (!ParseDoubles(f, 2, 2, v)) return lines_->Error("WAYPOINT: expected x y");
    return absl::OkStatus();
  }
  return absl::OkStatus();  // undocumented types: counted above, skipped
}

absl::StatusOr<bool> IlcReader::Next(SensorEvent* event) {
  if (held_) {
    *event = std::move(*held_);
    held_.reset();
    return true;
  }
  while (!done_) {
    absl::string_view line;
    absl::StatusOr<bool> got = lines_->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) {
      done_ = true;
      break;
    }
    if (line.empty()) continue;
    if (line[0] == '#') {
      ++stats_.header_lines;
      ParseHeaderLine(line, &header_);
      continue;
    }
    bool produced = false;
    SensorEvent parsed;
    absl::Status s = ParseLine(line, &produced, &parsed);
    if (!s.ok()) return s;
    if (produced) {
      if (pending_scan_ && !std::holds_alternative<BeaconScan>(parsed)) {
        // A non-scan line closes the pending scan: emit the scan now and keep
        // this line's event for the next call.
        held_ = std::move(parsed);
        *event = std::move(*pending_scan_);
        pending_scan_.reset();
        return true;
      }
      *event = std::move(parsed);
      return true;
    }
  }
  if (pending_scan_) {
    *event = std::move(*pending_scan_);
    pending_scan_.reset();
    return true;
  }
  return false;
}

absl::StatusOr<std::vector<IlcWaypoint>> ReadIlcWaypoints(const std::string& path) {
  absl::StatusOr<std::unique_ptr<LineReader>> lines = LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::vector<IlcWaypoint> out;
  absl::string_view line;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (line.find("\tTYPE_WAYPOINT\t") == absl::string_view::npos) continue;
    const std::vector<absl::string_view> f = SplitFields(line, "\t");
    int64_t t_ms;
    IlcWaypoint w;
    if (f.size() < 4 || !ParseInt64(f[0], &t_ms) || !ParseFiniteDouble(f[2], &w.x_m) ||
        !ParseFiniteDouble(f[3], &w.y_m)) {
      return (*lines)->Error("WAYPOINT: expected '<ms>\\tTYPE_WAYPOINT\\t<x>\\t<y>'");
    }
    w.t_ns = t_ms * 1'000'000;
    out.push_back(w);
  }
  std::stable_sort(out.begin(), out.end(),
                   [](const IlcWaypoint& a, const IlcWaypoint& b) { return a.t_ns < b.t_ns; });
  return out;
}

}  // namespace headway::io
