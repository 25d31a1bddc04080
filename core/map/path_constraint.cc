#include "core/map/path_constraint.h"

#include <algorithm>
#include <utility>

#include "core/geometry.h"

namespace headway::map {

bool PathConstraintSettings::IsValid(std::string* error) const {
  if (!(max_distance_m > 0)) {
    *error = "max_distance_m must be > 0";
    return false;
  }
  return true;
}

PathConstraint::PathConstraint(const std::vector<Segment>& paths, PathConstraintSettings settings) {
  if (paths.empty()) return;
  const double reach = settings.max_distance_m;
  Eigen::Vector2d lo = paths[0].a, hi = lo;
  for (const Segment& s : paths) {
    lo = lo.cwiseMin(s.a).cwiseMin(s.b);
    hi = hi.cwiseMax(s.a).cwiseMax(s.b);
  }
  lo -= Eigen::Vector2d(reach, reach);
  hi += Eigen::Vector2d(reach, reach);
  const double cell = 1 / static_cast<double>(kCellInv);
  origin_x_ = static_cast<float>(lo.x());
  origin_y_ = static_cast<float>(lo.y());
  cols_ = static_cast<int>(std::ceil((hi.x() - lo.x()) / cell));
  rows_ = static_cast<int>(std::ceil((hi.y() - lo.y()) / cell));
  dirs_.assign(static_cast<size_t>(cols_) * rows_ * kDirsPerCell, NAN);
  for (int r = 0; r < rows_; ++r) {
    for (int c = 0; c < cols_; ++c) {
      const Eigen::Vector2d p = lo + Eigen::Vector2d(c + 0.5, r + 0.5) * cell;
      // The nearest paths first, so crowded cells keep the closest ones.
      std::vector<std::pair<double, float>> near;
      for (const Segment& s : paths) {
        const double d = PointSegmentDistance(p, s.a, s.b);
        const Eigen::Vector2d v = s.b - s.a;
        if (d <= reach && v.squaredNorm() > 0)
          near.emplace_back(d, static_cast<float>(HeadingOf(v.x(), v.y())));
      }
      std::sort(near.begin(), near.end());
      float* out = &dirs_[(static_cast<size_t>(r) * cols_ + c) * kDirsPerCell];
      for (size_t k = 0; k < near.size() && k < static_cast<size_t>(kDirsPerCell); ++k)
        out[k] = near[k].second;
    }
  }
}

}  // namespace headway::map
