#include "core/map/path_constraint.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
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
  // Each cell looks only at the paths binned in its tile: a path goes to
  // every tile its box, grown by the reach, overlaps, so none within reach
  // of a cell is missed. Every path for every cell made a large venue's
  // start take minutes (cells x paths).
  const double tile_m = std::max(4 * reach, 8.0);
  const int tile_cols = static_cast<int>(std::ceil((hi.x() - lo.x()) / tile_m)) + 1;
  const int tile_rows = static_cast<int>(std::ceil((hi.y() - lo.y()) / tile_m)) + 1;
  std::vector<std::vector<int32_t>> tiles(static_cast<size_t>(tile_cols) * tile_rows);
  auto tile_of = [&](double v, double origin, int count) {
    return std::clamp(static_cast<int>((v - origin) / tile_m), 0, count - 1);
  };
  for (size_t i = 0; i < paths.size(); ++i) {
    const Eigen::Vector2d a = paths[i].a.cwiseMin(paths[i].b), b = paths[i].a.cwiseMax(paths[i].b);
    for (int ty = tile_of(a.y() - reach, lo.y(), tile_rows);
         ty <= tile_of(b.y() + reach, lo.y(), tile_rows); ++ty)
      for (int tx = tile_of(a.x() - reach, lo.x(), tile_cols);
           tx <= tile_of(b.x() + reach, lo.x(), tile_cols); ++tx)
        tiles[static_cast<size_t>(ty) * tile_cols + tx].push_back(static_cast<int32_t>(i));
  }
  std::vector<std::pair<double, float>> near;
  for (int r = 0; r < rows_; ++r) {
    for (int c = 0; c < cols_; ++c) {
      const Eigen::Vector2d p = lo + Eigen::Vector2d(c + 0.5, r + 0.5) * cell;
      // The nearest paths first, so crowded cells keep the closest ones.
      near.clear();
      for (const int32_t i :
           tiles[static_cast<size_t>(tile_of(p.y(), lo.y(), tile_rows)) * tile_cols +
                 tile_of(p.x(), lo.x(), tile_cols)]) {
        const Segment& s = paths[static_cast<size_t>(i)];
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
