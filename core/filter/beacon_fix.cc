#include "core/filter/beacon_fix.h"

#include <cmath>

#include "Eigen/Dense"

namespace headway::filter {

bool BeaconFixSettings::IsValid(std::string* error) const {
  if (!(shadowing_db > 0 && max_range_m > 0 && min_accuracy_m > 0) || min_beacons < 1 ||
      !(floor_height_m >= 0 && floor_height_m <= 100)) {
    *error =
        "beacon fix: shadowing_db, max_range_m, min_accuracy_m > 0, min_beacons >= 1 and "
        "floor_height_m in [0, 100]";
    return false;
  }
  return true;
}

std::optional<BeaconFix> FixFromScan(const BeaconScan& scan,
                                     const std::vector<map::MapBeacon>& beacons, int floor,
                                     const BeaconFixSettings& s) {
  struct Range {
    Eigen::Vector2d p;
    double d, sigma;
    double spread;  // how far from p the walker may be: weighs the centroid, gives its accuracy
  };
  std::vector<Range> ranges;
  for (const BeaconObservation& o : scan.observations) {
    if (!std::isfinite(o.rssi_dbm)) continue;
    for (const map::MapBeacon& b : beacons) {
      if (b.id != o.id) continue;
      const double n = b.path_loss_exponent > 0 ? b.path_loss_exponent : 2.0;
      const double p0 = o.tx_power_dbm != 0 ? o.tx_power_dbm : b.tx_power_dbm;
      const double d = std::pow(10.0, (p0 - o.rssi_dbm) / (10 * n));
      if (d > s.max_range_m) break;
      const double sigma_d = std::max(d, 0.3) * std::log(10.0) / (10 * n) * s.shadowing_db;
      // Floors in double: a map's floor numbers are not bounded here.
      const double dz =
          s.floor_height_m * std::abs(static_cast<double>(b.floor) - static_cast<double>(floor));
      if (dz == 0) {
        ranges.push_back({b.xy_m, std::max(d, 0.3), sigma_d, std::max(d, 0.3)});
        break;
      }
      // d_h = sqrt(d^2 - dz^2), with d's error times d / d_h (d_h taken
      // no smaller than that error). A beacon heard as if straight below
      // (d <= dz) places the walker anywhere within d of it, not on it.
      const double d_h = std::sqrt(std::max(0.0, d * d - dz * dz));
      const double sigma = std::max(sigma_d, sigma_d * d / std::max(d_h, sigma_d));
      ranges.push_back({b.xy_m, std::max(d_h, 0.3), sigma, std::max({d_h, sigma, 0.3})});
      break;
    }
  }
  if (static_cast<int>(ranges.size()) < s.min_beacons) return std::nullopt;
  // Weighted centroid: the start and the fallback.
  Eigen::Vector2d c = Eigen::Vector2d::Zero();
  double wsum = 0;
  for (const Range& r : ranges) {
    const double w = 1 / (r.spread * r.spread);
    c += w * r.p;
    wsum += w;
  }
  c /= wsum;
  BeaconFix fix;
  fix.t_ns = scan.t_ns;
  fix.floor = floor;
  fix.x_m = c.x();
  fix.y_m = c.y();
  double min_d = INFINITY;
  for (const Range& r : ranges) min_d = std::min(min_d, r.spread);
  fix.accuracy_m = std::max(s.min_accuracy_m, min_d);
  if (ranges.size() < 3) return fix;
  // The ranges must determine both directions, whatever the scale of the
  // weights: det / trace^2 is about the smaller eigenvalue over the larger.
  // Beacons (nearly) on a line, as along a corridor, leave the direction
  // across it to the ranges' magnitudes, and at the centroid, on their
  // line, not even that.
  auto well_posed = [](const Eigen::Matrix2d& m) {
    const double tr = m.trace();
    return tr > 0 && m.determinant() > 1e-12 * tr * tr;
  };
  Eigen::Vector2d x = c;
  Eigen::Matrix2d jtwj = Eigen::Matrix2d::Zero();
  for (int iter = 0; iter < 10; ++iter) {
    jtwj.setZero();
    Eigen::Vector2d jtwr = Eigen::Vector2d::Zero();
    for (const Range& r : ranges) {
      const Eigen::Vector2d v = x - r.p;
      const double dist = std::max(v.norm(), 1e-3);
      const Eigen::Vector2d j = v / dist;
      const double w = 1 / (r.sigma * r.sigma);
      jtwj += w * j * j.transpose();
      jtwr += w * j * (dist - r.d);
    }
    if (!well_posed(jtwj)) return fix;
    const Eigen::Vector2d dx = -jtwj.ldlt().solve(jtwr);
    x += dx;
    if (!x.allFinite() || (x - c).norm() > s.max_range_m) return fix;
    if (dx.norm() < 1e-3) break;
  }
  // (jtwj, at the last step's start, passed well_posed there.)
  const double accuracy = std::sqrt(std::max(0.0, jtwj.inverse().trace() / 2));
  // A solve less certain than its longest possible range (beacons nearly on
  // a line: thousands of metres across it) places the walker nowhere; the
  // centroid at least says which beacons are near.
  if (!(accuracy <= s.max_range_m)) return fix;
  fix.x_m = x.x();
  fix.y_m = x.y();
  fix.accuracy_m = std::max(s.min_accuracy_m, accuracy);
  return fix;
}

}  // namespace headway::filter
