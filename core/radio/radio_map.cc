#include "core/radio/radio_map.h"

#include <algorithm>
#include <cmath>
#include <fstream>

#include "absl/strings/str_cat.h"
#include "core/io/json.h"
#include "headway/v1/radio.pb.h"

namespace headway::radio {

bool RadioMapSettings::IsValid(std::string* error) const {
  if (!(max_age_s >= 0 && max_age_s <= 1e6)) {
    *error = "max_age_s must be in [0, 1e6] s";
  } else if (k < 1) {
    *error = "k must be >= 1";
  } else if (!(missing_dbm > -200 && missing_dbm < 0)) {
    *error = "missing_dbm must be in (-200, 0) dBm";
  } else if (min_common < 1) {
    *error = "min_common must be >= 1";
  } else if (!(min_accuracy_m > 0)) {
    *error = "min_accuracy_m must be > 0";
  } else {
    return true;
  }
  return false;
}

RadioMap::Signature RadioMap::Fresh(const BeaconScan& scan,
                                    absl::flat_hash_map<std::string, uint32_t>* add_to) const {
  Signature sig;
  const uint64_t max_age_ns = static_cast<uint64_t>(SToNs(s_.max_age_s));
  for (const BeaconObservation& o : scan.observations) {
    // t_ns 0: the client does not say when it was seen (taken as fresh).
    // Unsigned: any two int64 times differ by less than 2^64.
    const bool stale =
        o.t_ns != 0 &&
        o.t_ns<scan.t_ns&& static_cast<uint64_t>(scan.t_ns) - static_cast<uint64_t>(o.t_ns)>
            max_age_ns;
    if (stale || !std::isfinite(o.rssi_dbm)) continue;
    uint32_t id;
    if (auto it = ids_.find(o.id); it != ids_.end()) {
      id = it->second;
    } else if (add_to != nullptr) {
      id = add_to->emplace(o.id, static_cast<uint32_t>(add_to->size())).first->second;
    } else {
      continue;
    }
    sig.emplace_back(id, static_cast<float>(o.rssi_dbm));
  }
  std::sort(sig.begin(), sig.end());
  // One reading per access point (a scan can list one twice): the strongest.
  Signature unique;
  for (const auto& e : sig) {
    if (!unique.empty() && unique.back().first == e.first) {
      unique.back().second = std::max(unique.back().second, e.second);
    } else {
      unique.push_back(e);
    }
  }
  return unique;
}

void RadioMap::Add(const BeaconScan& scan, const Eigen::Vector2d& xy_m, int floor) {
  Signature sig = Fresh(scan, &ids_);
  if (sig.empty()) return;
  prints_.push_back({xy_m, floor, std::move(sig)});
}

double RadioMap::Distance(const Signature& a, const Signature& b) const {
  const float missing = static_cast<float>(s_.missing_dbm);
  double sum = 0;
  int n = 0, common = 0;
  size_t i = 0, j = 0;
  while (i < a.size() || j < b.size()) {
    float x, y;
    if (j == b.size() || (i < a.size() && a[i].first < b[j].first)) {
      x = a[i++].second;
      y = missing;
    } else if (i == a.size() || b[j].first < a[i].first) {
      x = missing;
      y = b[j++].second;
    } else {
      x = a[i++].second;
      y = b[j++].second;
      ++common;
    }
    sum += (x - y) * (x - y);
    ++n;
  }
  if (common < s_.min_common) return -1;
  return std::sqrt(sum / n);
}

std::optional<BeaconFix> RadioMap::Locate(const BeaconScan& scan) const {
  const Signature q = Fresh(scan, nullptr);
  if (static_cast<int>(q.size()) < s_.min_common) return std::nullopt;
  std::vector<std::pair<double, size_t>> near;  // (distance, print)
  for (size_t p = 0; p < prints_.size(); ++p) {
    const double d = Distance(q, prints_[p].signature);
    if (d >= 0) near.emplace_back(d, p);
  }
  if (near.empty()) return std::nullopt;
  const size_t k = std::min(near.size(), static_cast<size_t>(s_.k));
  std::partial_sort(near.begin(), near.begin() + k, near.end());
  std::vector<double> w(k);
  double w_sum = 0;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (size_t i = 0; i < k; ++i) {
    w[i] = 1.0 / (near[i].first + 1e-3);
    mean += w[i] * prints_[near[i].second].xy_m;
    w_sum += w[i];
  }
  mean /= w_sum;
  // The floor most of the weight is on.
  absl::flat_hash_map<int, double> by_floor;
  double spread2 = 0;
  for (size_t i = 0; i < k; ++i) {
    const Print& pr = prints_[near[i].second];
    by_floor[pr.floor] += w[i];
    spread2 += w[i] * (pr.xy_m - mean).squaredNorm();
  }
  BeaconFix fix;
  fix.t_ns = scan.t_ns;
  fix.x_m = mean.x();
  fix.y_m = mean.y();
  fix.floor = std::max_element(by_floor.begin(), by_floor.end(), [](const auto& a, const auto& b) {
                return a.second < b.second;
              })->first;
  fix.accuracy_m = std::max(s_.min_accuracy_m, std::sqrt(spread2 / w_sum));
  return fix;
}

absl::Status RadioMap::Save(const std::string& path, const std::string& map_id) const {
  v1::RadioMapFile f;
  f.set_format_version(1);
  f.set_map_id(map_id);
  f.mutable_access_points()->Reserve(static_cast<int>(ids_.size()));
  for (size_t i = 0; i < ids_.size(); ++i) f.add_access_points();
  for (const auto& [id, index] : ids_) f.set_access_points(static_cast<int>(index), id);
  for (const Print& p : prints_) {
    v1::RadioPrint* out = f.add_prints();
    out->set_x_m(p.xy_m.x());
    out->set_y_m(p.xy_m.y());
    out->set_floor(p.floor);
    for (const auto& [ap, rssi] : p.signature) {
      out->add_access_point(ap);
      out->add_rssi_dbm(rssi);
    }
  }
  const std::string tmp = path + ".tmp";
  {
    std::ofstream o(tmp, std::ios::binary | std::ios::trunc);
    if (!o || !f.SerializeToOstream(&o) || !o.flush())
      return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write"));
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write"));
  }
  return absl::OkStatus();
}

absl::StatusOr<RadioMap> RadioMap::Load(const std::string& path, RadioMapSettings settings) {
  absl::StatusOr<std::string> bytes = io::ReadFileToString(path, kMaxFileBytes);
  if (!bytes.ok()) return bytes.status();
  auto bad = [&path](const std::string& why) {
    return absl::DataLossError(absl::StrCat(path, ": ", why));
  };
  v1::RadioMapFile f;
  if (!f.ParseFromString(*bytes)) return bad("not a radio map, or truncated");
  if (f.access_points_size() > kMaxAccessPoints || f.prints_size() > kMaxPrints)
    return bad(absl::StrCat("more than ", kMaxAccessPoints, " access points or ", kMaxPrints,
                            " survey scans"));
  if (f.format_version() != 1)
    return bad(
        absl::StrCat("format_version ", f.format_version(), " is not one this build reads (1)"));
  RadioMap map(settings);
  for (int i = 0; i < f.access_points_size(); ++i) {
    if (!map.ids_.emplace(f.access_points(i), static_cast<uint32_t>(i)).second)
      return bad(
          absl::StrCat("access point '", f.access_points(i).substr(0, 64), "' listed twice"));
  }
  for (int i = 0; i < f.prints_size(); ++i) {
    const v1::RadioPrint& p = f.prints(i);
    const std::string where = absl::StrCat("print ", i, ": ");
    if (!(std::abs(p.x_m()) < 1e6 && std::abs(p.y_m()) < 1e6))
      return bad(where + "position is not in map metres");
    if (p.access_point_size() != p.rssi_dbm_size())
      return bad(where + "access_point and rssi_dbm differ in length");
    if (p.access_point_size() == 0 || p.access_point_size() > kMaxPrintEntries)
      return bad(absl::StrCat(where, "needs 1 to ", kMaxPrintEntries, " readings"));
    Print out{{p.x_m(), p.y_m()}, p.floor(), {}};
    for (int k = 0; k < p.access_point_size(); ++k) {
      if (p.access_point(k) >= static_cast<uint32_t>(f.access_points_size()))
        return bad(where + "access point index out of range");
      if (!(p.rssi_dbm(k) >= -200 && p.rssi_dbm(k) <= 50))
        return bad(where + "RSSI is not a plausible dBm value");
      out.signature.emplace_back(p.access_point(k), p.rssi_dbm(k));
    }
    std::sort(out.signature.begin(), out.signature.end());
    if (std::adjacent_find(out.signature.begin(), out.signature.end(),
                           [](const auto& a, const auto& b) { return a.first == b.first; }) !=
        out.signature.end())
      return bad(where + "an access point twice");
    map.prints_.push_back(std::move(out));
  }
  return map;
}

std::optional<Eigen::Vector2d> PlaceAt(const std::vector<SurveyPoint>& walk, int64_t t_ns) {
  auto after = std::lower_bound(walk.begin(), walk.end(), t_ns,
                                [](const SurveyPoint& p, int64_t t) { return p.t_ns < t; });
  if (after == walk.end()) return std::nullopt;
  if (after->t_ns == t_ns) return after->xy_m;
  if (after == walk.begin()) return std::nullopt;
  const SurveyPoint& before = *(after - 1);
  const double f =
      static_cast<double>(t_ns - before.t_ns) / static_cast<double>(after->t_ns - before.t_ns);
  return before.xy_m + f * (after->xy_m - before.xy_m);
}

int FloorAt(const std::vector<SurveyPoint>& walk, int64_t t_ns) {
  if (walk.empty()) return 0;
  const auto after = std::lower_bound(walk.begin(), walk.end(), t_ns,
                                      [](const SurveyPoint& p, int64_t t) { return p.t_ns < t; });
  if (after == walk.end()) return walk.back().floor;
  if (after == walk.begin()) return after->floor;
  const auto before = after - 1;
  return t_ns - before->t_ns < after->t_ns - t_ns ? before->floor : after->floor;
}

}  // namespace headway::radio
