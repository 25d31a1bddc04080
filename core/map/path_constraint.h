// Accessible paths and the heading constraint of eqs. (5)-(6): near a path
// the estimated heading is pulled towards the path direction, the closer
// the compass heading already is, the stronger: theta_final =
// theta_R + (2 dtheta / pi) * wrap(theta_compass - theta_R), with theta_R
// the direction (either way along a path within the threshold distance)
// nearest the compass heading and dtheta = |wrap(theta_compass - theta_R)|
// in [0, pi/2].
#ifndef HEADWAY_CORE_MAP_PATH_CONSTRAINT_H_
#define HEADWAY_CORE_MAP_PATH_CONSTRAINT_H_

#include <cmath>
#include <string>
#include <vector>

#include "core/map/geometry2d.h"

namespace headway::map {

struct PathConstraintSettings {
  double max_distance_m = 1.5;  // paths farther than this do not constrain
  bool IsValid(std::string* error) const;
};

// Paths are segments; their direction (and its opposite) is the heading of
// a -> b, radians clockwise from map north. The directions near each 0.5 m
// cell (the 4 nearest paths within max_distance_m of its centre) are looked
// up in a grid built once, so a particle's constraint is a few reads: the
// filters apply it to every particle at every step.
class PathConstraint {
 public:
  explicit PathConstraint(const std::vector<Segment>& paths, PathConstraintSettings settings = {});

  // Eqs. (5-6): the constrained heading; unchanged when no path is near.
  float Apply(float x_m, float y_m, float heading_rad) const {
    if (dirs_.empty()) return heading_rad;
    const float cx = (x_m - origin_x_) * kCellInv, cy = (y_m - origin_y_) * kCellInv;
    if (!(cx >= 0 && cy >= 0 && cx < cols_ && cy < rows_)) return heading_rad;
    const size_t cell = static_cast<size_t>(cy) * cols_ + static_cast<size_t>(cx);
    float best = 10, best_r = 0;
    for (int k = 0; k < kDirsPerCell; ++k) {
      const float dir = dirs_[cell * kDirsPerCell + k];
      if (!(dir >= -10)) break;  // NaN: no more directions
      // Wrapped without a loop: a restored or absurd heading of 1e32 rad
      // must not spin forever (a loop adding 2 pi changes nothing there).
      float d = heading_rad - dir;
      d -= 6.2831853f * NearestInteger(d * 0.15915494f);
      // Both ways along the path.
      float r = dir;
      if (d > 1.5707963f) {
        d -= 3.1415927f;
        r += 3.1415927f;
      } else if (d < -1.5707963f) {
        d += 3.1415927f;
        r -= 3.1415927f;
      }
      if (std::abs(d) < std::abs(best)) {
        best = d;
        best_r = r;
      }
    }
    if (best == 10) return heading_rad;
    return best_r + (2 * std::abs(best) / 3.1415927f) * best;
  }
  bool empty() const { return dirs_.empty(); }

  // std::nearbyint in the default rounding mode, inline (without SSE4.1 it
  // is a libm call, and this runs for every path near every particle):
  // adding and removing 1.5 * 2^23 rounds a magnitude below 2^22 to the
  // nearest integer, ties to even; larger ones take the call.
  static float NearestInteger(float v) {
    if (!(std::abs(v) < 0x1p22f)) return std::nearbyint(v);
    return std::copysign((std::abs(v) + 0x1.8p23f) - 0x1.8p23f, v);  // not folded: no -ffast-math
  }

 private:
  static constexpr float kCellInv = 2.0f;  // 0.5 m cells
  static constexpr int kDirsPerCell = 4;
  std::vector<float> dirs_;  // per cell, NaN-terminated
  float origin_x_ = 0, origin_y_ = 0;
  int cols_ = 0, rows_ = 0;
};

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_PATH_CONSTRAINT_H_
