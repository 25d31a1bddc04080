#include "core/map/path_constraint.h"

#include <cmath>
#include <string>

#include "core/geometry.h"

namespace headway::map {

bool PathConstraintSettings::IsValid(std::string* error) const {
  if (!(max_distance_m > 0)) {
    *error = "max_distance_m must be > 0";
    return false;
  }
  return true;
}

PathConstraint::PathConstraint(std::vector<Segment> paths, PathConstraintSettings settings)
    : paths_(std::move(paths)), s_(settings) {}

std::optional<double> PathConstraint::NearestDirection(const Eigen::Vector2d& p,
                                                       double compass) const {
  std::optional<double> best;
  double best_d = INFINITY;
  for (const Segment& s : paths_) {
    if (PointSegmentDistance(p, s.a, s.b) > s_.max_distance_m) continue;
    const Eigen::Vector2d d = s.b - s.a;
    if (d.squaredNorm() == 0) continue;
    const double dir = HeadingOf(d.x(), d.y());
    for (double r : {dir, WrapPi(dir + kPi)}) {
      const double diff = std::abs(WrapPi(compass - r));
      if (diff < best_d) {
        best_d = diff;
        best = r;
      }
    }
  }
  return best;
}

double PathConstraint::Apply(const Eigen::Vector2d& p, double compass) const {
  const std::optional<double> r = NearestDirection(p, compass);
  if (!r) return compass;
  const double diff = WrapPi(compass - *r);  // |diff| <= pi/2 by construction
  return WrapPi(*r + (2 * std::abs(diff) / kPi) * diff);
}

}  // namespace headway::map
