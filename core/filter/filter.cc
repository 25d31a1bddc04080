#include "core/filter/filter.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "core/geometry.h"

namespace headway::filter {

MapContext::MapContext(const map::FloorMap& m)
    : id(m.id),
      floor(m.floor),
      walls(m.walls),
      paths(m.paths),
      has_paths(!m.paths.empty()),
      beacons(m.beacons),
      venue(m.venue),
      map_from_magnetic_rad((m.declination_deg + m.north_rotation_deg) * kPi / 180),
      field_ut(m.field_ut),
      dip_deg(m.dip_deg) {
  for (const map::Transition& t : m.transitions) transitions.push_back(t.xy_m);
  bool any = false;
  auto grow = [&](const Eigen::Vector2d& p) {
    lo_m = any ? lo_m.cwiseMin(p) : p;
    hi_m = any ? hi_m.cwiseMax(p) : p;
    any = true;
  };
  if (!m.image.empty()) {
    grow(m.origin_m);
    grow(m.origin_m + Eigen::Vector2d(m.width_m(), m.height_m()));
  }
  for (const auto* segments : {&m.walls, &m.paths})
    for (const map::Segment& s : *segments) {
      grow(s.a);
      grow(s.b);
    }
  for (const map::MapBeacon& b : m.beacons) grow(b.xy_m);
  if (!any) {
    lo_m = Eigen::Vector2d::Constant(-kUnboundedExtentM);
    hi_m = Eigen::Vector2d::Constant(kUnboundedExtentM);
  }
  if (m.image.empty() || m.image.type() != CV_8UC1) return;
  cols_ = m.image.cols;
  rows_ = m.image.rows;
  origin_x_ = static_cast<float>(m.origin_m.x());
  origin_y_ = static_cast<float>(m.origin_m.y());
  inv_res_ = static_cast<float>(1 / m.resolution_m);
  free_.resize(static_cast<size_t>(cols_) * rows_);
  for (int r = 0; r < rows_; ++r) {
    const uint8_t* row = m.image.ptr<uint8_t>(rows_ - 1 - r);
    for (int c = 0; c < cols_; ++c) {
      const double v = row[c];
      const double occupancy = m.negate ? v / 255.0 : (255.0 - v) / 255.0;
      free_[static_cast<size_t>(r) * cols_ + c] = occupancy < m.free_thresh;
    }
  }
}

std::optional<Eigen::Vector2d> MapContext::NearestFree(const Eigen::Vector2d& p,
                                                       double max_m) const {
  if (IsFree(static_cast<float>(p.x()), static_cast<float>(p.y()))) return p;
  if (free_.empty()) return p;
  // Rings of pixels around p, nearest first within each ring.
  const double res = 1 / static_cast<double>(inv_res_);
  const int max_ring = static_cast<int>(std::ceil(max_m * inv_res_));
  for (int ring = 1; ring <= max_ring; ++ring) {
    std::optional<Eigen::Vector2d> best;
    double best_d = INFINITY;
    // The ring's cells only, row by row (its top and bottom rows whole, the
    // rows between at their two ends): the whole square each ring made a
    // 20 m search at 5 cm 85 million tests.
    for (int dy = -ring; dy <= ring; ++dy) {
      const int dx_step = std::abs(dy) == ring ? 1 : 2 * ring;
      for (int dx = -ring; dx <= ring; dx += dx_step) {
        const Eigen::Vector2d q = p + Eigen::Vector2d(dx, dy) * res;
        if (!IsFree(static_cast<float>(q.x()), static_cast<float>(q.y()))) continue;
        const double d = (q - p).squaredNorm();
        if (d < best_d) {
          best_d = d;
          best = q;
        }
      }
    }
    if (best) return best;
  }
  return std::nullopt;
}

Eigen::Vector2d ModeChangeCorrection(const ModeChange& mc) {
  Eigen::Vector2d d = Eigen::Vector2d::Zero();
  for (const ModeChange::PastStep& p : mc.since_change) {
    const double wrong = p.heading_rad, right = p.heading_rad - p.offset_rad;
    d += p.length_m *
         Eigen::Vector2d(std::sin(right) - std::sin(wrong), std::cos(right) - std::cos(wrong));
  }
  return d;
}

}  // namespace headway::filter
