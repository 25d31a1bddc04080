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
  bool Crosses(const Eigen::Vector2d& from, const Eigen::Vector2d& to) const;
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

  // Clearance field: per kClearCellM cell, a lower bound on the distance
  // from any point of the cell to the nearest wall, in cm, saturating at
  // 255 (a step is at most ~1.4 m). Covers the walls' grid.
  void BuildClearance();
  // The field at p, cm (0 outside it).
  int ClearanceCm(const Eigen::Vector2d& p) const;
  static constexpr double kClearCellM = 0.25;
  int clear_nx_ = 0, clear_ny_ = 0;
  std::vector<uint8_t> clear_cm_;
};

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_WALL_INDEX_H_
