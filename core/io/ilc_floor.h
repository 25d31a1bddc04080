// Reader for an Indoor Location Competition floor folder: floor_info.json,
// floor_image.png, geojson_map.json and (derived) georef.json.
#ifndef HEADWAY_CORE_IO_ILC_FLOOR_H_
#define HEADWAY_CORE_IO_ILC_FLOOR_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "core/map/floor_map.h"
#include "opencv2/core.hpp"

namespace headway::io {

struct IlcFloor {
  std::string name;    // e.g. "site1/F1" (from georef.json, else the two folders)
  double width_m = 0;  // extent of floor_image.png in map metres
  double height_m = 0;
  cv::Mat image;  // BGR floor plan; row 0 is the top (max y)
  // Clockwise angle from map +y to true north, degrees (0 without georef).
  double rotation_deg = 0;
  // The polygons are placed in the map frame: by georef.json ("georef.json")
  // or, without it, by ILC's Web Mercator extent ("mercator-extent").
  bool has_georef = false;
  std::string georef = "none";
  std::string map_error;  // why the polygons could not be placed, if so
  // Shop and outline polygons (outer rings) in map metres, from the GeoJSON
  // through the georef transform; empty without geojson_map.json.
  std::vector<std::vector<Eigen::Vector2d>> polygons_m;
  std::vector<int> polygon_feature;  // GeoJSON feature index of each polygon (0 = outline)
  int geojson_features = 0;

  double metres_per_pixel() const { return image.cols > 0 ? width_m / image.cols : 0; }
  // Map metres -> image pixel (column, row).
  Eigen::Vector2d ToPixel(const Eigen::Vector2d& xy_m) const {
    return {xy_m.x() * image.cols / width_m, (height_m - xy_m.y()) * image.rows / height_m};
  }
};

// Loads a floor folder. floor_info.json and floor_image.png are required;
// geojson_map.json and georef.json are used when present (without
// georef.json the polygons are placed by the Web Mercator extent of their
// bounding box, ILC's own convention; rotation 0).
absl::StatusOr<IlcFloor> ReadIlcFloor(const std::string& dir);

// A mall's skeleton spurs into every shop front and around every pillar, and
// eq. (6) pulls a walker crossing one towards it; only the long corridor
// axes are kept as paths. Chosen on ILC F2 and judged on F1; F1 alone ties
// every length from 20 m up (docs/positioning.md, "ilc").
constexpr double kIlcMinPathLengthM = 20;

// An Indoor Location Competition floor folder as a map: the GeoJSON
// polygons (through georef.json) give the walls (every polygon edge) and the
// image: inside the floor outline (feature 0, possibly several parts) free,
// inside shops occupied. Outline polygons are drawn first.
// Needs georef.json. resolution_m: of the generated occupancy image. With
// with_paths the accessible paths (eqs. (5)-(6)) are the free area's
// skeleton, as map::ExtractWallsAndPaths finds it (the GeoJSON has none),
// its pieces shorter than kIlcMinPathLengthM dropped; `headway map build`
// extracts its own instead.
absl::StatusOr<map::FloorMap> ImportIlcFloor(const std::string& floor_dir,
                                             double resolution_m = 0.1, bool with_paths = true);
// The same from a floor already read with io::ReadIlcFloor.
absl::StatusOr<map::FloorMap> FloorMapFromIlc(const IlcFloor& floor, double resolution_m = 0.1,
                                              bool with_paths = true);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_ILC_FLOOR_H_
