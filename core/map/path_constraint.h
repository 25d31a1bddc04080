// Accessible paths and the heading constraint of eqs. (5)-(6): near a path
// the estimated heading is pulled towards the path direction, the closer
// the compass heading already is, the stronger: theta_final =
// theta_R + (2 dtheta / pi) * wrap(theta_compass - theta_R), with theta_R
// the nearest of both directions of every path within the threshold
// distance and dtheta = |wrap(theta_compass - theta_R)| in [0, pi/2].
#ifndef HEADWAY_CORE_MAP_PATH_CONSTRAINT_H_
#define HEADWAY_CORE_MAP_PATH_CONSTRAINT_H_

#include <optional>
#include <vector>

#include "core/map/geometry2d.h"

namespace headway::map {

struct PathConstraintSettings {
  double max_distance_m = 1.5;  // paths farther than this do not constrain
  bool IsValid(std::string* error) const;
};

// Paths are segments; their direction (and its opposite) is the heading of
// a -> b, radians clockwise from map north.
class PathConstraint {
 public:
  explicit PathConstraint(std::vector<Segment> paths, PathConstraintSettings settings = {});
  // The constrained heading; the compass heading unchanged when no path is
  // near. The nearest direction wins at crossings (eq. 6).
  double Apply(const Eigen::Vector2d& position, double compass_heading_rad) const;
  // The path direction eq. (5) would use, if any.
  std::optional<double> NearestDirection(const Eigen::Vector2d& position,
                                         double compass_heading_rad) const;

 private:
  std::vector<Segment> paths_;
  PathConstraintSettings s_;
};

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_PATH_CONSTRAINT_H_
