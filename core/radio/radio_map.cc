#include "core/radio/radio_map.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>

#include "Eigen/Cholesky"
#include "Eigen/Eigenvalues"
#include "absl/container/flat_hash_set.h"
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
  } else if (estimator != "knn" && estimator != "pathloss") {
    *error = "estimator must be knn or pathloss, got '" + estimator + "'";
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

void RadioMap::Add(const BeaconScan& scan, const Eigen::Vector2d& xy_m, int floor, int source) {
  Signature sig = Fresh(scan, &ids_);
  if (sig.empty()) return;
  single_floor_ = single_floor_ && (prints_.empty() || prints_.front().floor == floor);
  prints_.push_back({xy_m, floor, std::move(sig), source});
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
  if (s_.estimator == "pathloss" && !models_.empty()) return LocatePathLoss(q, scan.t_ns);
  return LocateKnn(q, scan.t_ns);
}

std::optional<BeaconFix> RadioMap::LocateKnn(const Signature& q, int64_t t_ns,
                                             int exclude_source) const {
  std::vector<std::pair<double, size_t>> near;  // (distance, print)
  for (size_t p = 0; p < prints_.size(); ++p) {
    if (exclude_source >= 0 && prints_[p].source == exclude_source) continue;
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
  fix.t_ns = t_ns;
  fix.x_m = mean.x();
  fix.y_m = mean.y();
  fix.floor = std::max_element(by_floor.begin(), by_floor.end(), [](const auto& a, const auto& b) {
                return a.second < b.second;
              })->first;
  fix.accuracy_m = accuracy_scale_ * std::max(s_.min_accuracy_m, std::sqrt(spread2 / w_sum));
  return fix;
}

void RadioMap::CalibrateAccuracy() {
  std::vector<size_t> sourced;
  absl::flat_hash_set<int> sources;
  for (size_t i = 0; i < prints_.size(); ++i) {
    if (prints_[i].source < 0) continue;
    sourced.push_back(i);
    sources.insert(prints_[i].source);
  }
  if (sources.size() < 2) return;  // nothing to check against: keep the scale
  // At most this many located prints (each a pass over the survey).
  constexpr size_t kQueries = 400;
  constexpr size_t kMinChecked = 20;
  constexpr double kGaussianMedian = 1.1774;  // median |e| / sigma of a 2-D Gaussian
  const size_t stride = std::max<size_t>(1, (sourced.size() + kQueries - 1) / kQueries);
  std::vector<double> ratio;
  for (size_t k = 0; k < sourced.size(); k += stride) {
    const Print& p = prints_[sourced[k]];
    const std::optional<BeaconFix> fix = LocateKnn(p.signature, 0, p.source);
    // A fix on another floor says nothing about the radius.
    if (!fix || fix->floor != p.floor) continue;
    const double stated_m = fix->accuracy_m / accuracy_scale_;  // before any scale
    ratio.push_back((Eigen::Vector2d(fix->x_m, fix->y_m) - p.xy_m).norm() / stated_m);
  }
  if (ratio.size() < kMinChecked) return;
  const auto mid = ratio.begin() + static_cast<std::ptrdiff_t>(ratio.size() / 2);
  std::nth_element(ratio.begin(), mid, ratio.end());
  accuracy_scale_ = std::clamp(*mid / kGaussianMedian, 1.0, kMaxAccuracyScale);
}

namespace {
constexpr double kLn10 = 2.302585092994046;
// The model's RSSI at distance d (at least 1 m), dBm.
double ModelDbm(double p0, double n, double d) {
  return p0 - 10 * n * std::log10(std::max(d, 1.0));
}
}  // namespace

void RadioMap::Prepare() {
  models_.clear();
  extent_.clear();
  if (s_.estimator != "pathloss") {
    CalibrateAccuracy();
    return;
  }
  struct Reading {
    Eigen::Vector2d xy;
    double rssi;
    int floor;
  };
  std::vector<std::vector<Reading>> by_ap(ids_.size());
  for (const Print& p : prints_) {
    auto [it, fresh] = extent_.try_emplace(p.floor, p.xy_m, p.xy_m);
    it->second.first = it->second.first.cwiseMin(p.xy_m);
    it->second.second = it->second.second.cwiseMax(p.xy_m);
    for (const auto& [ap, rssi] : p.signature) by_ap[ap].push_back({p.xy_m, rssi, p.floor});
  }
  models_.assign(ids_.size(), PathLoss{});
  constexpr size_t kMinReadings = 8;
  for (size_t ap = 0; ap < by_ap.size(); ++ap) {
    std::vector<Reading>& r = by_ap[ap];
    if (r.size() < kMinReadings) continue;
    // The floor most readings are on; the others do not see it directly.
    absl::flat_hash_map<int, int> floors;
    for (const Reading& x : r) ++floors[x.floor];
    const int floor =
        std::max_element(floors.begin(), floors.end(), [](const auto& a, const auto& b) {
          return a.second < b.second;
        })->first;
    r.erase(std::remove_if(r.begin(), r.end(), [&](const Reading& x) { return x.floor != floor; }),
            r.end());
    if (r.size() < kMinReadings) continue;
    // Start: the strong readings' weighted centre, then Gauss-Newton on
    // (x, y, p0, n) with weak priors (n near 2.5, the position near the start).
    double top = -1e9;
    for (const Reading& x : r) top = std::max(top, x.rssi);
    Eigen::Vector2d c = Eigen::Vector2d::Zero();
    double wsum = 0;
    for (const Reading& x : r) {
      const double w = std::pow(10.0, (x.rssi - top) / 10);
      c += w * x.xy;
      wsum += w;
    }
    c /= wsum;
    Eigen::Vector4d th(c.x(), c.y(), top + 10, 2.5);
    for (int iter = 0; iter < 15; ++iter) {
      Eigen::Matrix4d h = Eigen::Matrix4d::Zero();
      Eigen::Vector4d g = Eigen::Vector4d::Zero();
      for (const Reading& x : r) {
        const Eigen::Vector2d dv = th.head<2>() - x.xy;
        const double d = dv.norm();
        const double res = x.rssi - ModelDbm(th[2], th[3], d);
        Eigen::Vector4d j;  // d res / d theta
        const Eigen::Vector2d dd =
            d > 1 ? Eigen::Vector2d(10 * th[3] / kLn10 * dv / (d * d)) : Eigen::Vector2d::Zero();
        j << dd, -1, 10 * std::log10(std::max(d, 1.0));
        const double hw = std::abs(res) <= 6 ? 1.0 : 6 / std::abs(res);  // Huber, 6 dB
        h += hw * j * j.transpose();
        g += hw * j * res;
      }
      h(0, 0) += 0.01;  // 10 m position prior in dB^2 terms
      h(1, 1) += 0.01;
      g[0] += 0.01 * (th[0] - c.x());
      g[1] += 0.01 * (th[1] - c.y());
      h(3, 3) += 1.0;  // n near 2.5 within ~1
      g[3] += th[3] - 2.5;
      const Eigen::Vector4d step = h.ldlt().solve(-g);
      if (!step.allFinite()) break;
      th += step;
      th[3] = std::clamp(th[3], 1.5, 5.0);
      if (step.norm() < 1e-3) break;
    }
    if (!th.allFinite()) continue;
    double ss = 0;
    for (const Reading& x : r) {
      const double res = x.rssi - ModelDbm(th[2], th[3], (th.head<2>() - x.xy).norm());
      ss += res * res;
    }
    PathLoss& m = models_[ap];
    m.ok = true;
    m.xy_m = th.head<2>();
    m.p0_dbm = th[2];
    m.n = th[3];
    m.sigma_db = std::max(3.0, std::sqrt(ss / static_cast<double>(r.size())));
    m.floor = floor;
  }
}

size_t RadioMap::modelled_access_points() const {
  return static_cast<size_t>(
      std::count_if(models_.begin(), models_.end(), [](const PathLoss& m) { return m.ok; }));
}

std::optional<BeaconFix> RadioMap::LocatePathLoss(const Signature& q, int64_t t_ns) const {
  std::vector<std::pair<const PathLoss*, double>> heard;
  absl::flat_hash_map<int, int> floors;
  for (const auto& [ap, rssi] : q) {
    if (ap < models_.size() && models_[ap].ok) {
      heard.emplace_back(&models_[ap], rssi);
      ++floors[models_[ap].floor];
    }
  }
  if (static_cast<int>(heard.size()) < s_.min_common) return std::nullopt;
  const int floor =
      std::max_element(floors.begin(), floors.end(), [](const auto& a, const auto& b) {
        return a.second < b.second;
      })->first;
  const auto ext = extent_.find(floor);
  if (ext == extent_.end()) return std::nullopt;
  auto cost = [&](const Eigen::Vector2d& p) {
    double c = 0;
    for (const auto& [m, rssi] : heard) {
      const double z = (rssi - ModelDbm(m->p0_dbm, m->n, (p - m->xy_m).norm())) / m->sigma_db;
      c += std::abs(z) <= 2 ? z * z : 4 * std::abs(z) - 4;  // Huber at 2 sigma
    }
    return c;
  };
  // A 2 m grid over the floor's survey, then Gauss-Newton from its best cell.
  constexpr double kGridM = 2.0;
  const Eigen::Vector2d lo = ext->second.first, hi = ext->second.second;
  Eigen::Vector2d best = lo;
  double best_cost = std::numeric_limits<double>::infinity();
  for (double x = lo.x(); x <= hi.x() + 1e-9; x += kGridM) {
    for (double y = lo.y(); y <= hi.y() + 1e-9; y += kGridM) {
      const double c = cost({x, y});
      if (c < best_cost) {
        best_cost = c;
        best = {x, y};
      }
    }
  }
  Eigen::Matrix2d h = Eigen::Matrix2d::Identity() * 1e-6;
  for (int iter = 0; iter < 10; ++iter) {
    h = Eigen::Matrix2d::Identity() * 1e-6;
    Eigen::Vector2d g = Eigen::Vector2d::Zero();
    for (const auto& [m, rssi] : heard) {
      const Eigen::Vector2d dv = best - m->xy_m;
      const double d = dv.norm();
      const double z = (rssi - ModelDbm(m->p0_dbm, m->n, d)) / m->sigma_db;
      const Eigen::Vector2d j =
          d > 1 ? Eigen::Vector2d(10 * m->n / kLn10 * dv / (d * d) / m->sigma_db)
                : Eigen::Vector2d::Zero();
      const double hw = std::abs(z) <= 2 ? 1.0 : 2 / std::abs(z);
      h += hw * j * j.transpose();
      g += hw * j * z;
    }
    const Eigen::Vector2d step = h.ldlt().solve(-g);
    if (!step.allFinite() || step.norm() > 10) break;  // flat or lost: keep the grid's cell
    best += step;
    if (step.norm() < 1e-3) break;
  }
  // The fit's 1-sigma radius: the information's weaker direction.
  const double min_info = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(h).eigenvalues()[0];
  const double radius = min_info > 0 ? 1 / std::sqrt(min_info) : 1e3;
  BeaconFix fix;
  fix.t_ns = t_ns;
  fix.x_m = best.x();
  fix.y_m = best.y();
  fix.floor = floor;
  fix.accuracy_m = std::clamp(radius, s_.min_accuracy_m, 100.0);
  return fix;
}

absl::Status RadioMap::Save(const std::string& path, const std::string& map_id) const {
  v1::RadioMapFile f;
  f.set_format_version(1);
  f.set_map_id(map_id);
  f.set_accuracy_scale(accuracy_scale_);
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
  // 0: a file from before the scale (its fixes as stated).
  if (f.accuracy_scale() != 0 &&
      !(f.accuracy_scale() >= 1 && f.accuracy_scale() <= kMaxAccuracyScale))
    return bad(absl::StrCat("accuracy_scale ", f.accuracy_scale(), " is not in [1, ",
                            kMaxAccuracyScale, "]"));
  map.accuracy_scale_ = f.accuracy_scale() == 0 ? 1 : f.accuracy_scale();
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
    map.single_floor_ =
        map.single_floor_ && (map.prints_.empty() || map.prints_.front().floor == out.floor);
    map.prints_.push_back(std::move(out));
  }
  map.Prepare();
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
