#include "core/map/wall_index.h"

#include <algorithm>
#include <cmath>

namespace headway::map {

WallIndex::WallIndex(std::vector<Segment> walls, double cell_m)
    : walls_(std::move(walls)), cell_m_(cell_m > 0 ? cell_m : 1.0) {
  Eigen::Vector2d lo(0, 0), hi(0, 0);
  if (!walls_.empty()) {
    lo = hi = walls_[0].a;
    for (const Segment& s : walls_) {
      lo = lo.cwiseMin(s.a).cwiseMin(s.b);
      hi = hi.cwiseMax(s.a).cwiseMax(s.b);
    }
  }
  origin_ = lo - Eigen::Vector2d(cell_m_, cell_m_);
  nx_ = static_cast<int>(std::ceil((hi.x() - origin_.x()) / cell_m_)) + 2;
  ny_ = static_cast<int>(std::ceil((hi.y() - origin_.y()) / cell_m_)) + 2;
  // Two passes: count, then fill (compact, cache friendly).
  std::vector<std::vector<int32_t>> cells(static_cast<size_t>(nx_) * ny_);
  for (size_t i = 0; i < walls_.size(); ++i) {
    const Segment& s = walls_[i];
    const Eigen::Vector2d a = s.a.cwiseMin(s.b), b = s.a.cwiseMax(s.b);
    const int x0 = static_cast<int>((a.x() - origin_.x()) / cell_m_);
    const int x1 = static_cast<int>((b.x() - origin_.x()) / cell_m_);
    const int y0 = static_cast<int>((a.y() - origin_.y()) / cell_m_);
    const int y1 = static_cast<int>((b.y() - origin_.y()) / cell_m_);
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        // Only cells the segment really touches (expanded by a hair).
        const Eigen::Vector2d c0 = origin_ + Eigen::Vector2d(x, y) * cell_m_;
        const Eigen::Vector2d c1 = c0 + Eigen::Vector2d(cell_m_, cell_m_);
        const Eigen::Vector2d mid = (c0 + c1) / 2;
        if (PointSegmentDistance(mid, s.a, s.b) > cell_m_ * 0.7072) continue;
        cells[static_cast<size_t>(y) * nx_ + x].push_back(static_cast<int32_t>(i));
      }
    }
  }
  cell_start_.assign(cells.size() + 1, 0);
  for (size_t c = 0; c < cells.size(); ++c) {
    cell_start_[c + 1] = cell_start_[c] + static_cast<int32_t>(cells[c].size());
  }
  ids_.reserve(cell_start_.back());
  for (const auto& c : cells) ids_.insert(ids_.end(), c.begin(), c.end());
}

template <typename F>
void WallIndex::ForCells(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi, bool dedupe,
                         F&& f) const {
  // A wall spans several cells; queries that count remember what they have
  // seen in a local list (a query meets a few dozen walls at most), so the
  // index stays immutable and safe to share between threads.
  std::vector<int32_t> seen;
  const int x0 = std::max(0, static_cast<int>(std::floor((lo.x() - origin_.x()) / cell_m_)));
  const int x1 = std::min(nx_ - 1, static_cast<int>(std::floor((hi.x() - origin_.x()) / cell_m_)));
  const int y0 = std::max(0, static_cast<int>(std::floor((lo.y() - origin_.y()) / cell_m_)));
  const int y1 = std::min(ny_ - 1, static_cast<int>(std::floor((hi.y() - origin_.y()) / cell_m_)));
  for (int y = y0; y <= y1; ++y) {
    for (int x = x0; x <= x1; ++x) {
      const size_t c = static_cast<size_t>(y) * nx_ + x;
      for (int32_t k = cell_start_[c]; k < cell_start_[c + 1]; ++k) {
        const int32_t id = ids_[k];
        if (dedupe) {
          if (std::find(seen.begin(), seen.end(), id) != seen.end()) continue;
          seen.push_back(id);
        }
        if (f(walls_[id])) return;
      }
    }
  }
}

bool WallIndex::Crosses(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const {
  bool hit = false;
  ForCells(from.cwiseMin(to), from.cwiseMax(to), /*dedupe=*/false, [&](const Segment& w) {
    hit = SegmentsIntersect(from, to, w.a, w.b);
    return hit;
  });
  return hit;
}

int WallIndex::CountCrossings(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const {
  int n = 0;
  ForCells(from.cwiseMin(to), from.cwiseMax(to), /*dedupe=*/true, [&](const Segment& w) {
    n += SegmentsIntersect(from, to, w.a, w.b) ? 1 : 0;
    return false;
  });
  return n;
}

int WallIndex::CountNear(const Eigen::Vector2d& p, double radius_m) const {
  int n = 0;
  const Eigen::Vector2d r(radius_m, radius_m);
  ForCells(p - r, p + r, /*dedupe=*/true, [&](const Segment& w) {
    n += PointSegmentDistance(p, w.a, w.b) <= radius_m ? 1 : 0;
    return false;
  });
  return n;
}

}  // namespace headway::map
