// Angle and attitude helpers shared by the pipeline and the evaluation.
#ifndef HEADWAY_CORE_GEOMETRY_H_
#define HEADWAY_CORE_GEOMETRY_H_

#include <cmath>

#include "Eigen/Core"
#include "Eigen/Geometry"

namespace headway {

inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kDegPerRad = 180.0 / kPi;

// Wraps an angle to (-pi, pi].
inline double WrapPi(double a_rad) {
  a_rad = std::remainder(a_rad, 2.0 * kPi);
  return a_rad <= -kPi ? a_rad + 2.0 * kPi : a_rad;
}
// Wraps an angle to [0, 2*pi).
inline double Wrap2Pi(double a_rad) {
  a_rad = std::fmod(a_rad, 2.0 * kPi);
  return a_rad < 0 ? a_rad + 2.0 * kPi : a_rad;
}

// Heading of a horizontal map-frame direction, radians clockwise from north.
inline double HeadingOf(double east, double north) { return std::atan2(east, north); }

// Android "azimuth": heading of the device +y axis projected on the
// horizontal plane, radians clockwise from north, for a device->ENU rotation.
inline double DeviceYAzimuth(const Eigen::Quaterniond& device_to_enu) {
  const Eigen::Vector3d y = device_to_enu * Eigen::Vector3d::UnitY();
  return HeadingOf(y.x(), y.y());
}

// Angle of the device +y axis above or below the horizontal plane, radians in
// [0, pi/2]; near pi/2 the azimuth is ill-defined.
inline double DeviceYElevation(const Eigen::Quaterniond& device_to_enu) {
  const Eigen::Vector3d y = device_to_enu * Eigen::Vector3d::UnitY();
  return std::asin(std::min(1.0, std::abs(y.z())));
}

// Rotation about the map z axis that turns headings clockwise by h_rad.
inline Eigen::Quaterniond HeadingRotation(double h_rad) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(-h_rad, Eigen::Vector3d::UnitZ()));
}

}  // namespace headway

#endif  // HEADWAY_CORE_GEOMETRY_H_
