#include "core/radio/radio_map.h"

#include <algorithm>
#include <cmath>

namespace headway::radio {

bool RadioMapSettings::IsValid(std::string* error) const {
  if (!(max_age_s >= 0)) {
    *error = "max_age_s must be >= 0";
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
  const int64_t max_age_ns = SToNs(s_.max_age_s);
  for (const BeaconObservation& o : scan.observations) {
    if (scan.t_ns - o.t_ns > max_age_ns || !std::isfinite(o.rssi_dbm)) continue;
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
  double w_sum = 0;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (size_t i = 0; i < k; ++i) {
    const double w = 1.0 / (near[i].first + 1e-3);
    mean += w * prints_[near[i].second].xy_m;
    w_sum += w;
  }
  mean /= w_sum;
  // The floor most of the weight is on.
  absl::flat_hash_map<int, double> by_floor;
  double spread2 = 0;
  for (size_t i = 0; i < k; ++i) {
    const double w = 1.0 / (near[i].first + 1e-3);
    const Print& pr = prints_[near[i].second];
    by_floor[pr.floor] += w;
    spread2 += w * (pr.xy_m - mean).squaredNorm();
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

}  // namespace headway::radio
