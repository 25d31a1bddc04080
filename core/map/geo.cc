#include "core/map/geo.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace headway::map {
namespace {

constexpr double kA = 6378137.0;          // WGS84 semi-major axis, m
constexpr double kE2 = 6.69437999014e-3;  // first eccentricity squared
constexpr double kRadPerDeg = 3.14159265358979323846 / 180;

}  // namespace

bool LocalTangentPlane::IsValidOrigin(double lat_deg, double lon_deg, std::string* error) {
  if (!(std::abs(lat_deg) < 89) || !(std::abs(lon_deg) <= 180)) {
    *error = absl::StrCat("origin (", lat_deg, ", ", lon_deg,
                          ") deg: latitude must be within (-89, 89), longitude within [-180, 180]");
    return false;
  }
  return true;
}

LocalTangentPlane::LocalTangentPlane(double lat0_deg, double lon0_deg)
    : lat0_deg_(lat0_deg), lon0_deg_(lon0_deg) {
  const double s = std::sin(lat0_deg * kRadPerDeg);
  const double w = std::sqrt(1 - kE2 * s * s);
  const double meridian_m = kA * (1 - kE2) / (w * w * w);  // north-south radius
  const double normal_m = kA / w;                          // east-west radius
  m_per_deg_lat_ = meridian_m * kRadPerDeg;
  m_per_deg_lon_ = normal_m * std::cos(lat0_deg * kRadPerDeg) * kRadPerDeg;
}

Eigen::Vector2d LocalTangentPlane::ToLocal(double lat_deg, double lon_deg) const {
  const double dlon = std::remainder(lon_deg - lon0_deg_, 360.0);
  return {dlon * m_per_deg_lon_, (lat_deg - lat0_deg_) * m_per_deg_lat_};
}

Eigen::Vector2d LocalTangentPlane::ToWgs84(const Eigen::Vector2d& en) const {
  return {lat0_deg_ + en.y() / m_per_deg_lat_,
          std::remainder(lon0_deg_ + en.x() / m_per_deg_lon_, 360.0)};
}

}  // namespace headway::map
