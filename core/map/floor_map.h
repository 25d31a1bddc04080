// A floor map: an occupancy image with ROS map_server semantics plus what
// headway needs (walls, accessible paths, beacons, north and declination,
// initial-pose hints). Descriptor format: maps/README.md.
#ifndef HEADWAY_CORE_MAP_FLOOR_MAP_H_
#define HEADWAY_CORE_MAP_FLOOR_MAP_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "core/map/geometry2d.h"
#include "opencv2/core.hpp"

namespace headway::map {

struct MapBeacon {
  std::string id;
  Eigen::Vector2d xy_m = Eigen::Vector2d::Zero();
  int floor = 0;
  double tx_power_dbm = -59;        // RSSI at 1 m
  double path_loss_exponent = 2.0;  // log-distance model
};

struct InitialPoseHint {
  Eigen::Vector2d xy_m = Eigen::Vector2d::Zero();
  double radius_m = 2.0;  // 1-sigma spread
  bool has_heading = false;
  double heading_deg = 0;  // clockwise from map north
};

// Where one can change floors: stairs, elevator, escalator, ramp.
struct Transition {
  Eigen::Vector2d xy_m = Eigen::Vector2d::Zero();
  std::string kind;  // free text (IMDF's unit category)
  std::string id;    // optional (IMDF's unit id)
};

struct FloorMap {
  std::string id;
  int floor = 0;
  // Maps of one venue (the same non-empty name, the same frame) are its
  // levels: a session moves to the level of the floor it is on.
  std::string venue;
  std::vector<Transition> transitions;
  // ROS map_server keys.
  std::string image_file;      // as written in the descriptor (relative to it)
  cv::Mat image;               // 8-bit grey, row 0 = top (max y)
  double resolution_m = 0.05;  // metres per pixel
  Eigen::Vector2d origin_m = Eigen::Vector2d::Zero();  // lower-left pixel corner
  bool negate = false;
  double occupied_thresh = 0.65, free_thresh = 0.196;
  // headway keys.
  double north_rotation_deg = 0;  // clockwise from map +y to true north
  double declination_deg = 0;     // magnetic, east positive
  // The site's geomagnetic field (e.g. WMM), for the online magnetometer
  // calibration's consistency check; 0 = unknown.
  double field_ut = 0;
  double dip_deg = 0;  // inclination, positive: the field points down
  std::vector<Segment> walls, paths;
  std::vector<MapBeacon> beacons;
  std::vector<InitialPoseHint> initial_poses;

  double width_m() const { return image.cols * resolution_m; }
  double height_m() const { return image.rows * resolution_m; }
  // Occupancy probability of the pixel under a point (ROS semantics), -1
  // outside the image.
  double Occupancy(const Eigen::Vector2d& xy_m) const;
  bool IsFree(const Eigen::Vector2d& xy_m) const {
    const double p = Occupancy(xy_m);
    return p >= 0 && p < free_thresh;
  }
};

// Loads a descriptor (headway's, or a plain ROS map_server YAML) and its
// image. Errors name the file (and line for descriptor problems).
absl::StatusOr<FloorMap> LoadFloorMap(const std::string& yaml_path);

// A floor's image and everything drawn on it within kMaxFloorSpanM on each
// side (the largest single floors, airport terminals, are 1-2 km): past it
// the grids a map's context builds (walls 1 m, paths 0.5 m cells) would
// take gigabytes, and the cause is nearly always coordinates in two frames.
inline constexpr double kMaxFloorSpanM = 2000;
absl::Status CheckFloorExtent(const FloorMap& map);
// Writes the descriptor; writes the image beside it when `write_image`.
absl::Status SaveFloorMap(const FloorMap& map, const std::string& yaml_path, bool write_image);

// Segments (walls, or path centre lines) from a plain GeoJSON file in map
// metres: LineString and
// MultiLineString features give their segments, Polygon and MultiPolygon
// features the edges of every ring. Self-intersecting rings, empty or
// malformed geometry are errors naming the feature.
absl::StatusOr<std::vector<Segment>> ReadGeoJsonSegments(const std::string& path);

// Image, walls (red), paths with direction arrows (blue) and beacons
// (green) for people to check a map.
cv::Mat RenderFloorMap(const FloorMap& map, double px_per_m);

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_FLOOR_MAP_H_
