// 2-D geometry for maps and the particle filter: segments, intersection,
// point-segment distance. Map frame, metres.
#ifndef HEADWAY_CORE_MAP_GEOMETRY2D_H_
#define HEADWAY_CORE_MAP_GEOMETRY2D_H_

#include "Eigen/Core"

namespace headway::map {

struct Segment {
  Eigen::Vector2d a, b;
};

// True when segments p0-p1 and q0-q1 intersect (touching counts). Uses the
// bounding-box rejection and sign tests of Antonio's "Faster line segment
// intersection" (Graphics Gems III) before any division.
bool SegmentsIntersect(const Eigen::Vector2d& p0, const Eigen::Vector2d& p1,
                       const Eigen::Vector2d& q0, const Eigen::Vector2d& q1);

// Distance from p to the segment a-b.
double PointSegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                            const Eigen::Vector2d& b);

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_GEOMETRY2D_H_
