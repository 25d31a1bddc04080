// The built-in office floor the simulator walks in: walls as line segments,
// a corridor graph for routes and BLE beacon positions. 60 m x 40 m: a ring
// corridor (2.4 m wide north/south, 2.0 m east/west) around two blocks of
// rooms split by a 3 m cross corridor, perimeter offices with 1 m doors, and
// an open lounge in the north-west corner. Map frame: x east, y north, metres.
#ifndef HEADWAY_CORE_SIM_OFFICE_H_
#define HEADWAY_CORE_SIM_OFFICE_H_

#include <string>
#include <utility>
#include <vector>

#include "Eigen/Core"
#include "core/map/floor_map.h"
#include "core/map/geometry2d.h"

namespace headway::sim {

using Segment = map::Segment;

struct SimBeacon {
  std::string id;
  Eigen::Vector2d xy_m;
  double height_m = 2.5;
  double tx_power_dbm = -59.0;      // RSSI at 1 m
  double path_loss_exponent = 2.0;  // log-distance model
};

struct OfficeLayout {
  double width_m = 0, height_m = 0;
  std::vector<Segment> walls;
  std::vector<Eigen::Vector2d> nodes;      // corridor graph vertices
  std::vector<std::pair<int, int>> edges;  // undirected
  std::vector<int> lap;                    // node indices of the standard lap (closed loop)
  std::vector<SimBeacon> beacons;
};

const OfficeLayout& BuiltInOffice();

// The simulator's office as a map: walls rasterised at `resolution_m`,
// corridor centre lines as paths, the beacons and a start hint.
map::FloorMap OfficeFloorMap(double resolution_m = 0.05);

// Number of walls the segment a-b crosses.
int CountWallCrossings(const OfficeLayout& office, const Eigen::Vector2d& a,
                       const Eigen::Vector2d& b);

}  // namespace headway::sim

#endif  // HEADWAY_CORE_SIM_OFFICE_H_
