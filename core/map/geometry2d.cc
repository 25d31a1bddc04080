#include "core/map/geometry2d.h"

#include <algorithm>
#include <cmath>

namespace headway::map {

bool SegmentsIntersect(const Eigen::Vector2d& p0, const Eigen::Vector2d& p1,
                       const Eigen::Vector2d& q0, const Eigen::Vector2d& q1) {
  const Eigen::Vector2d a = p1 - p0, b = q0 - q1, c = p0 - q0;
  // Bounding boxes on x, then y (cheap rejection for the common case).
  if (std::max(p0.x(), p1.x()) < std::min(q0.x(), q1.x()) ||
      std::max(q0.x(), q1.x()) < std::min(p0.x(), p1.x()) ||
      std::max(p0.y(), p1.y()) < std::min(q0.y(), q1.y()) ||
      std::max(q0.y(), q1.y()) < std::min(p0.y(), p1.y())) {
    return false;
  }
  const double denom = a.y() * b.x() - a.x() * b.y();
  const double alpha = b.y() * c.x() - b.x() * c.y();
  const double beta = a.x() * c.y() - a.y() * c.x();
  if (denom == 0) {
    // Parallel (or a degenerate segment): they meet only when collinear,
    // i.e. each segment's line passes through the other's start; with the
    // boxes overlapping that is an intersection.
    const double ca = a.x() * c.y() - a.y() * c.x();
    const double cb = b.x() * c.y() - b.y() * c.x();
    return ca == 0 && cb == 0;
  }
  if (denom > 0) return alpha >= 0 && alpha <= denom && beta >= 0 && beta <= denom;
  return alpha <= 0 && alpha >= denom && beta <= 0 && beta >= denom;
}

double PointSegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                            const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return (a + t * ab - p).norm();
}

}  // namespace headway::map
