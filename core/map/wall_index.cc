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
  BuildClearance();
}

void WallIndex::BuildClearance() {
  constexpr double kMaxCm = 255;
  double clear_m = kFinestClearCellM;
  while ((nx_ * cell_m_ / clear_m) * (ny_ * cell_m_ / clear_m) > kMaxClearCells) clear_m *= 2;
  clear_inv_m_ = 1 / clear_m;
  const double half_diag_m = clear_m * std::sqrt(0.5);
  // Walls farther than this from a cell's centre cannot lower its value.
  const double reach_m = kMaxCm / 100 + half_diag_m;
  clear_nx_ = static_cast<int>(std::ceil(nx_ * cell_m_ / clear_m));
  clear_ny_ = static_cast<int>(std::ceil(ny_ * cell_m_ / clear_m));
  std::vector<double> nearest_m(static_cast<size_t>(clear_nx_) * clear_ny_, reach_m);
  // Per wall, the cells within reach of it (cheaper than per cell: walls
  // are few and short next to the floor's area).
  for (const Segment& w : walls_) {
    const Eigen::Vector2d lo = w.a.cwiseMin(w.b).array() - reach_m - origin_.array();
    const Eigen::Vector2d hi = w.a.cwiseMax(w.b).array() + reach_m - origin_.array();
    const int x0 = std::max(0, static_cast<int>(std::floor(lo.x() / clear_m)));
    const int y0 = std::max(0, static_cast<int>(std::floor(lo.y() / clear_m)));
    const int x1 = std::min(clear_nx_ - 1, static_cast<int>(std::floor(hi.x() / clear_m)));
    const int y1 = std::min(clear_ny_ - 1, static_cast<int>(std::floor(hi.y() / clear_m)));
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        const Eigen::Vector2d centre = origin_ + clear_m * Eigen::Vector2d(x + 0.5, y + 0.5);
        double& d = nearest_m[static_cast<size_t>(y) * clear_nx_ + x];
        d = std::min(d, PointSegmentDistance(centre, w.a, w.b));
      }
    }
  }
  // Any point of a cell lies within half its diagonal of the centre; 1 mm
  // more covers rounding (SegmentsIntersect counts touching as crossing).
  clear_cm_.resize(nearest_m.size());
  for (size_t i = 0; i < nearest_m.size(); ++i) {
    const double cm = std::floor((nearest_m[i] - half_diag_m - 0.001) * 100);
    clear_cm_[i] = static_cast<uint8_t>(std::clamp(cm, 0.0, kMaxCm));
  }
}

template <typename F>
void WallIndex::ForCells(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi, bool dedupe,
                         F&& f) const {
  // A wall spans several cells; queries that count remember what they have
  // seen in a per-thread list (a query meets a few dozen walls at most), so
  // the index stays immutable and safe to share between threads, and a
  // query (one per filter step) allocates nothing. No f calls back here.
  thread_local std::vector<int32_t> seen;
  seen.clear();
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

bool WallIndex::SegmentCrosses(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const {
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
