// A uniform-grid index over wall segments so that a particle's step (or a
// beacon's line of sight) tests only the walls in the cells it passes.
#ifndef HEADWAY_CORE_MAP_WALL_INDEX_H_
#define HEADWAY_CORE_MAP_WALL_INDEX_H_

#include <cstdint>
#include <vector>

#include "core/map/geometry2d.h"

namespace headway::map {

// Immutable after construction: const queries are safe from many threads.
class WallIndex {
 public:
  // cell_m: grid cell size, metres (about a corridor width works well).
  explicit WallIndex(std::vector<Segment> walls, double cell_m = 1.0);

  // Does the straight move from -> to cross any wall? A move shorter than
  // the clearances at its two ends together (the clearance field below)
  // crosses none: two reads answer most particle steps, and the answer is
  // the same as the segment tests'.
  // Inline: the filters ask it of every particle at every step, and the
  // clearance reads alone answer almost all of those.
  bool Crosses(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const {
    // Every point of the move lies within the start's clearance of the start
    // or within the end's of the end when the two add up to more than its
    // length: no wall can touch it then.
    const double length2_cm2 = (to - from).squaredNorm() * 1e4;
    const int sum_cm = ClearanceCm(from) + ClearanceCm(to);
    if (length2_cm2 < static_cast<double>(sum_cm) * sum_cm) return false;
    return SegmentCrosses(from, to);
  }
  // Number of walls crossed (each wall once).
  int CountCrossings(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const;
  // Walls with a point within radius_m of p: N_wall of eq. (13).
  int CountNear(const Eigen::Vector2d& p, double radius_m) const;

  const std::vector<Segment>& walls() const { return walls_; }

 private:
  // Visits the wall ids of the cells overlapping the box [lo, hi].
  template <typename F>
  void ForCells(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi, bool dedupe, F&& f) const;

  std::vector<Segment> walls_;
  double cell_m_;
  Eigen::Vector2d origin_;
  int nx_ = 0, ny_ = 0;
  std::vector<int32_t> cell_start_;  // CSR layout: ids of cell c in [start[c], start[c+1])
  std::vector<int32_t> ids_;

  // Clearance field: per cell (kFinestClearCellM or coarser), a lower bound on the distance
  // from any point of the cell to the nearest wall, in cm, saturating at
  // 255 (a step is at most ~1.4 m). Covers the walls' grid.
  void BuildClearance();
  // The field at p, cm (0 outside it).
  int ClearanceCm(const Eigen::Vector2d& p) const {
    const double cx = (p.x() - origin_.x()) * clear_inv_m_;
    const double cy = (p.y() - origin_.y()) * clear_inv_m_;
    if (!(cx >= 0 && cy >= 0 && cx < clear_nx_ && cy < clear_ny_)) return 0;
    return clear_cm_[static_cast<size_t>(cy) * clear_nx_ + static_cast<size_t>(cx)];
  }
  // Crosses() where the clearance field cannot tell: the segment tests.
  bool SegmentCrosses(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const;
  // The field's cell: 0.125 m, coarser only where a floor would need more
  // than kMaxClearCells of them (finer cells lose less of the clearance to
  // their half diagonal, so fewer steps need the segment tests).
  static constexpr double kFinestClearCellM = 0.125;
  static constexpr double kMaxClearCells = 4e6;  // about (a row or column more), one byte each
  double clear_inv_m_ = 1 / kFinestClearCellM;   // 1 / the cell, 1/m
  int clear_nx_ = 0, clear_ny_ = 0;
  std::vector<uint8_t> clear_cm_;
};

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_WALL_INDEX_H_
