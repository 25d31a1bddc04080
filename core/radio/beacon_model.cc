#include "core/radio/beacon_model.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <tuple>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "core/io/line_reader.h"

namespace headway::radio {
namespace {

struct Fit {
  double p0_dbm, exponent, rms_db;
};

// Least squares of rssi = p0 - 10 n log10(d), n kept within bounds.
Fit FitLogDistance(const std::vector<std::pair<double, double>>& log_d_rssi,
                   const BeaconModelSettings& s) {
  double sx = 0, sy = 0, sxx = 0, sxy = 0;
  const double n = static_cast<double>(log_d_rssi.size());
  for (const auto& [x, y] : log_d_rssi) {
    sx += x;
    sy += y;
    sxx += x * x;
    sxy += x * y;
  }
  const double var = sxx - sx * sx / n;
  double slope = var > 1e-9 ? (sxy - sx * sy / n) / var : -20.0;
  const double exponent = std::clamp(-slope / 10, s.min_exponent, s.max_exponent);
  slope = -10 * exponent;
  const double p0 = (sy - slope * sx) / n;
  double ss = 0;
  for (const auto& [x, y] : log_d_rssi) ss += (y - p0 - slope * x) * (y - p0 - slope * x);
  return {p0, exponent, std::sqrt(ss / n)};
}

}  // namespace

bool BeaconModelSettings::IsValid(std::string* error) const {
  if (min_readings < 3 || !(min_exponent > 0 && max_exponent >= min_exponent) ||
      !(min_distance_m > 0) || !(floor_height_m >= 0 && floor_height_m <= 100)) {
    *error =
        "beacon model: min_readings >= 3, 0 < min_exponent <= max_exponent, min_distance_m > 0, "
        "floor_height_m in [0, 100]";
    return false;
  }
  return true;
}

std::vector<FittedBeacon> FitBeacons(const std::vector<BeaconReading>& readings,
                                     const std::vector<BeaconSite>& sites,
                                     const BeaconModelSettings& s) {
  std::string error;
  if (!s.IsValid(&error)) return {};  // bounds out of order would be UB in std::clamp
  std::map<std::string, std::vector<const BeaconReading*>> by_id;
  for (const BeaconReading& r : readings) by_id[r.id].push_back(&r);
  struct Pair {
    double rms_db;
    std::string id;
    size_t site;
    Fit fit;
    int readings;
  };
  std::vector<Pair> pairs;
  for (const auto& [id, rs] : by_id) {
    if (static_cast<int>(rs.size()) < s.min_readings) continue;
    for (size_t k = 0; k < sites.size(); ++k) {
      std::vector<std::pair<double, double>> pts;
      pts.reserve(rs.size());
      for (const BeaconReading* r : rs) {
        const double dz = s.floor_height_m * (r->floor - sites[k].floor);
        const double d = std::max(s.min_distance_m,
                                  std::sqrt((r->xy_m - sites[k].xy_m).squaredNorm() + dz * dz));
        pts.emplace_back(std::log10(d), r->rssi_dbm);
      }
      const Fit f = FitLogDistance(pts, s);
      pairs.push_back({f.rms_db, id, k, f, static_cast<int>(rs.size())});
    }
  }
  // A pair's cost: its squared residual minus that of a constant RSSI (no
  // distance model), summed over the transmitter's readings; negative =
  // the site explains the readings. A transmitter pairs only when its site
  // explains at least kMinExplained of their variance (a stray phone in the
  // survey does not take a site), and the pairing minimises the total cost:
  // exhaustively for small venues (IPIN: 6 x 6), greedily beyond.
  constexpr double kMinExplained = 0.1;
  std::vector<std::string> ids;
  std::vector<double> null_sse;
  for (const auto& [id, rs] : by_id) {
    if (static_cast<int>(rs.size()) < s.min_readings) continue;
    double mean = 0;
    for (const BeaconReading* r : rs) mean += r->rssi_dbm;
    mean /= static_cast<double>(rs.size());
    double sse = 0;
    for (const BeaconReading* r : rs) sse += (r->rssi_dbm - mean) * (r->rssi_dbm - mean);
    ids.push_back(id);
    null_sse.push_back(sse);
  }
  const size_t n_sites = sites.size();
  auto pair_at = [&](size_t k, size_t site) -> const Pair& { return pairs[k * n_sites + site]; };
  // The cost of pairing k with site, or +inf when it explains too little.
  auto cost = [&](size_t k, size_t site) {
    const Pair& p = pair_at(k, site);
    const double sse = p.rms_db * p.rms_db * p.readings;
    return sse <= (1 - kMinExplained) * null_sse[k] ? sse - null_sse[k] : INFINITY;
  };
  std::vector<int> best(ids.size(), -1);
  if (ids.size() <= 8 && n_sites <= 8) {
    // Lower bound of what transmitters k.. can still add: their best costs.
    std::vector<double> bound(ids.size() + 1, 0.0);
    for (size_t k = ids.size(); k-- > 0;) {
      double m = 0;
      for (size_t j = 0; j < n_sites; ++j) m = std::min(m, cost(k, j));
      bound[k] = bound[k + 1] + m;
    }
    std::vector<int> choice(ids.size(), -1);
    std::vector<bool> taken(n_sites, false);
    double best_cost = 0;  // pairing nothing
    std::function<void(size_t, double)> search = [&](size_t k, double so_far) {
      if (so_far + bound[k] >= best_cost) return;
      if (k == ids.size()) {
        best_cost = so_far;
        best = choice;
        return;
      }
      for (size_t j = 0; j < n_sites; ++j) {
        const double c = cost(k, j);
        if (taken[j] || !std::isfinite(c)) continue;
        taken[j] = true;
        choice[k] = static_cast<int>(j);
        search(k + 1, so_far + c);
        taken[j] = false;
      }
      choice[k] = -1;  // k unpaired
      search(k + 1, so_far);
    };
    search(0, 0.0);
  } else {
    std::vector<std::tuple<double, size_t, size_t>> order;
    for (size_t k = 0; k < ids.size(); ++k)
      for (size_t j = 0; j < n_sites; ++j)
        if (std::isfinite(cost(k, j))) order.emplace_back(cost(k, j), k, j);
    std::sort(order.begin(), order.end());
    std::vector<bool> site_used(n_sites, false);
    for (const auto& [c, k, j] : order) {
      if (best[k] >= 0 || site_used[j]) continue;
      best[k] = static_cast<int>(j);
      site_used[j] = true;
    }
  }
  std::vector<FittedBeacon> out;
  for (size_t k = 0; k < ids.size(); ++k) {
    if (best[k] < 0) continue;
    const Pair& p = pair_at(k, static_cast<size_t>(best[k]));
    FittedBeacon b;
    b.beacon.id = p.id;
    b.beacon.xy_m = sites[p.site].xy_m;
    b.beacon.floor = sites[p.site].floor;
    b.beacon.tx_power_dbm = p.fit.p0_dbm;
    b.beacon.path_loss_exponent = p.fit.exponent;
    b.site = sites[p.site].name;
    b.readings = p.readings;
    b.rms_db = p.rms_db;
    out.push_back(std::move(b));
  }
  std::sort(out.begin(), out.end(),
            [](const FittedBeacon& a, const FittedBeacon& b) { return a.site < b.site; });
  return out;
}

absl::StatusOr<std::vector<BeaconSite>> ReadIpinBeaconSites(const std::string& path,
                                                            const map::LocalTangentPlane& frame) {
  absl::StatusOr<std::unique_ptr<io::LineReader>> lines = io::LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::vector<BeaconSite> out;
  absl::string_view line;
  bool header = true;
  while (true) {
    absl::StatusOr<bool> got = (*lines)->Next(&line);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (absl::StripAsciiWhitespace(line).empty()) continue;
    std::vector<absl::string_view> f = io::SplitFields(line, ",");
    for (absl::string_view& v : f) {
      v = absl::StripAsciiWhitespace(v);
      if (v.size() >= 2 && v.front() == '"' && v.back() == '"') v = v.substr(1, v.size() - 2);
    }
    if (header) {
      header = false;
      if (f.empty() || absl::AsciiStrToLower(f[0]) != "bleid")
        return (*lines)->Error("expected the header 'bleID,Lat,Lon,floor'");
      continue;
    }
    BeaconSite site;
    double lat = 0, lon = 0;
    int64_t floor = 0;
    if (f.size() < 4 || f[0].empty() || !io::ParseFiniteDouble(f[1], &lat) ||
        !io::ParseFiniteDouble(f[2], &lon) || !io::ParseInt64(f[3], &floor) || std::abs(lat) > 90 ||
        std::abs(lon) > 180 || std::abs(floor) > 1000) {
      return (*lines)->Error("expected bleID,Lat,Lon,floor (degrees, integer floor)");
    }
    if (out.size() >= 100'000) return (*lines)->Error("more than 100,000 beacons");
    site.name = std::string(f[0]);
    site.xy_m = frame.ToLocal(lat, lon);
    site.floor = static_cast<int>(floor);
    out.push_back(std::move(site));
  }
  return out;
}

}  // namespace headway::radio
