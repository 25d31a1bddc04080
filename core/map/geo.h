// WGS84 latitude / longitude to a local metric frame and back: east and
// north of an origin on a plane tangent to the ellipsoid there. Venues are
// surveyed in WGS84 (IMDF, IPIN logfiles); the filters run in metres.
#ifndef HEADWAY_CORE_MAP_GEO_H_
#define HEADWAY_CORE_MAP_GEO_H_

#include <string>

#include "Eigen/Core"

namespace headway::map {

// Scales the degrees by the ellipsoid's radii of curvature at the origin
// (not a true tangent-plane projection): against east-north-up through
// ECEF the error is under 1 cm within 300 m of the origin and ~10 cm at
// 1 km (it grows as distance^2 / earth radius); venues span a few hundred
// metres.
class LocalTangentPlane {
 public:
  // Origin latitude within (-89, 89) deg, longitude within [-180, 180].
  static bool IsValidOrigin(double lat_deg, double lon_deg, std::string* error);
  LocalTangentPlane(double lat0_deg, double lon0_deg);

  // East, north of the origin, m. Longitudes wrap across the antimeridian.
  Eigen::Vector2d ToLocal(double lat_deg, double lon_deg) const;
  // The inverse of ToLocal: (lat, lon) in degrees.
  Eigen::Vector2d ToWgs84(const Eigen::Vector2d& east_north_m) const;

  double lat0_deg() const { return lat0_deg_; }
  double lon0_deg() const { return lon0_deg_; }

 private:
  double lat0_deg_, lon0_deg_;
  double m_per_deg_lat_, m_per_deg_lon_;
};

}  // namespace headway::map

#endif  // HEADWAY_CORE_MAP_GEO_H_
