// Apple's Indoor Mapping Data Format (IMDF): a venue as a folder of GeoJSON
// feature collections in WGS84 (level.geojson, unit.geojson,
// opening.geojson, and optionally fixture.geojson, anchor.geojson,
// venue.geojson). Each level becomes a floor map in one local east-north
// frame: units that people walk in are free, the rest of the level
// occupied; unit boundaries are walls except where an opening (a door)
// lies on them; fixtures are obstacles; paths are the free area's skeleton.
#ifndef HEADWAY_CORE_IO_IMDF_H_
#define HEADWAY_CORE_IO_IMDF_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "core/map/floor_map.h"

namespace headway::io {

struct ImdfVenue {
  std::string name;
  double origin_lat_deg = 0, origin_lon_deg = 0;  // the local frame's origin
  // By ordinal, floor = ordinal; each lists its units between levels
  // (stairs, elevators, escalators, ramps) as transitions.
  std::vector<map::FloorMap> floors;
  int openings = 0;            // door segments cut into unit walls
  int openings_off_walls = 0;  // door segments on no unit edge (ignored)
};

// Reads the folder. Limits: files of at most 64 MiB, 1,000,000 vertices in
// all; errors name the file and feature.
absl::StatusOr<ImdfVenue> ImportImdf(const std::string& dir, double resolution_m = 0.1,
                                     bool with_paths = true);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_IMDF_H_
