#include "core/radio/beacon_model.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <memory>
#include <set>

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
      !(min_distance_m > 0)) {
    *error =
        "beacon model: min_readings >= 3, 0 < min_exponent <= max_exponent, min_distance_m > 0";
    return false;
  }
  return true;
}

std::vector<FittedBeacon> FitBeacons(const std::vector<BeaconReading>& readings,
                                     const std::vector<BeaconSite>& sites,
                                     const BeaconModelSettings& s) {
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
        const double d = std::max(s.min_distance_m, (r->xy_m - sites[k].xy_m).norm());
        pts.emplace_back(std::log10(d), r->rssi_dbm);
      }
      const Fit f = FitLogDistance(pts, s);
      pairs.push_back({f.rms_db, id, k, f, static_cast<int>(rs.size())});
    }
  }
  // The pairing with the least total squared residual: every reading
  // counts the same, so a transmitter heard a few times cannot take a site
  // by fitting it loosely. Exhaustive for small venues (IPIN: 6 x 6),
  // greedy by squared residual per reading beyond.
  std::vector<std::string> ids;
  for (const auto& [id, rs] : by_id) {
    if (static_cast<int>(rs.size()) >= s.min_readings) ids.push_back(id);
  }
  const size_t n_sites = sites.size();
  auto cost = [&](size_t id_index, size_t site) -> const Pair& {
    return pairs[id_index * n_sites + site];
  };
  std::vector<int> best(ids.size(), -1);
  if (!ids.empty() && n_sites > 0 && ids.size() <= 8 && n_sites <= 8) {
    // Each transmitter gets a distinct site, or none when sites run out.
    std::vector<int> choice(ids.size(), -1);
    std::vector<bool> taken(n_sites, false);
    double best_cost = INFINITY;
    const size_t pairs_wanted = std::min(ids.size(), n_sites);
    std::function<void(size_t, double, size_t)> search = [&](size_t k, double so_far,
                                                             size_t placed) {
      if (so_far >= best_cost) return;
      if (k == ids.size()) {
        if (placed == pairs_wanted) {
          best_cost = so_far;
          best = choice;
        }
        return;
      }
      if (ids.size() - k > pairs_wanted - placed) {  // may stay unpaired
        choice[k] = -1;
        search(k + 1, so_far, placed);
      }
      for (size_t j = 0; j < n_sites; ++j) {
        if (taken[j]) continue;
        const Pair& p = cost(k, j);
        taken[j] = true;
        choice[k] = static_cast<int>(j);
        search(k + 1, so_far + p.rms_db * p.rms_db * p.readings, placed + 1);
        taken[j] = false;
      }
      choice[k] = -1;
    };
    search(0, 0.0, 0);
  } else {
    std::vector<const Pair*> order;
    for (const Pair& p : pairs) order.push_back(&p);
    std::sort(order.begin(), order.end(), [](const Pair* a, const Pair* b) {
      return a->rms_db != b->rms_db ? a->rms_db < b->rms_db : a->id < b->id;
    });
    std::set<std::string> ids_used;
    std::set<size_t> sites_used;
    for (const Pair* p : order) {
      if (ids_used.count(p->id) || sites_used.count(p->site)) continue;
      ids_used.insert(p->id);
      sites_used.insert(p->site);
      const size_t k = std::find(ids.begin(), ids.end(), p->id) - ids.begin();
      best[k] = static_cast<int>(p->site);
    }
  }
  std::vector<FittedBeacon> out;
  for (size_t k = 0; k < ids.size(); ++k) {
    if (best[k] < 0) continue;
    const Pair& p = cost(k, static_cast<size_t>(best[k]));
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
