// Core sensor and ground-truth types: the frames-and-units contract.
//
// Device frame: Android sensor frame (x right of the screen, y up along the
// screen, z out of the screen). Map frame: metres, x east, y north, z up.
// Time: int64 nanoseconds on the device clock. Headings: radians clockwise
// from map north, so a step of length L moves x += L*sin(h), y += L*cos(h)
// (paper eq. 7). See docs/conventions.md.
#ifndef HEADWAY_CORE_TYPES_H_
#define HEADWAY_CORE_TYPES_H_

#include <cstdint>
#include <string>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "absl/strings/string_view.h"

namespace headway {

// One inertial sample on the merged clock (see ImuMerger). A sensor that was
// not measured (or could not be interpolated) has its has_* flag false and its
// value unspecified.
struct ImuSample {
  int64_t t_ns = 0;                                      // device clock, ns
  Eigen::Vector3d accel_mps2 = Eigen::Vector3d::Zero();  // specific force, m/s^2
  Eigen::Vector3d gyro_radps = Eigen::Vector3d::Zero();  // angular rate, rad/s
  Eigen::Vector3d mag_ut = Eigen::Vector3d::Zero();      // raw field, uT
  bool has_accel = false;
  bool has_gyro = false;
  bool has_mag = false;
};

struct PressureSample {
  int64_t t_ns = 0;
  double pressure_hpa = 0.0;
};

enum class BeaconKind { kUnspecified = 0, kBle = 1, kWifi = 2 };

// One received signal strength of one transmitter.
struct BeaconObservation {
  int64_t t_ns = 0;  // when the signal was received, ns
  std::string id;    // "UUID:major:minor", BSSID, or a map beacon id
  BeaconKind kind = BeaconKind::kUnspecified;
  double rssi_dbm = 0.0;
  double tx_power_dbm = 0.0;  // at 1 m; 0 = unknown
};

// An absolute position fix (e.g. from beacons), map frame.
struct BeaconFix {
  int64_t t_ns = 0;
  double x_m = 0.0;
  double y_m = 0.0;
  int floor = 0;
  double accuracy_m = 0.0;  // 1-sigma horizontal radius
};

// How the phone is carried (paper section III.B).
enum class CarryingMode {
  kUnknown = 0,
  kHandheld = 1,  // texting / AR, in front of the body
  kCalling = 2,   // at the ear
  kSwinging = 3,  // in the swinging hand
  kPocket = 4,    // trouser pocket
};
inline constexpr int kNumCarryingModes = 5;
// For values read from outside (snapshots): is `m` one of the modes above?
inline bool IsCarryingMode(CarryingMode m) {
  return static_cast<int>(m) >= 0 && static_cast<int>(m) < kNumCarryingModes;
}

// "handheld", "calling", "swinging", "pocket" or "unknown".
absl::string_view CarryingModeName(CarryingMode mode);
// Inverse of CarryingModeName; false when the name is not one of them.
bool ParseCarryingMode(absl::string_view name, CarryingMode* mode);

// Ground-truth pose of the phone.
struct PoseTruth {
  int64_t t_ns = 0;
  Eigen::Vector3d position_m = Eigen::Vector3d::Zero();  // map frame
  // Rotates device-frame vectors into the map (ENU) frame.
  Eigen::Quaterniond device_to_map = Eigen::Quaterniond::Identity();
  bool has_attitude = false;
  double walking_heading_rad = 0.0;  // clockwise from map north
  bool has_walking_heading = false;
  CarryingMode mode = CarryingMode::kUnknown;
  int floor = 0;
};

// A true step (heel strike) with its length.
struct StepTruth {
  int64_t t_ns = 0;
  double length_m = 0.0;
  double frequency_hz = 0.0;
};

// A storey's height where a venue states none, m: the barometer counts
// floors by it, and ranges to beacons on other floors are slant by it.
inline constexpr double kDefaultStoreyHeightM = 3.5;

inline constexpr double kNsPerS = 1e9;
inline double NsToS(int64_t t_ns) { return static_cast<double>(t_ns) / kNsPerS; }
// |a - b| without int64 overflow (any two times, e.g. from different clocks).
inline uint64_t AbsDiffNs(int64_t a, int64_t b) {
  return a >= b ? static_cast<uint64_t>(a) - static_cast<uint64_t>(b)
                : static_cast<uint64_t>(b) - static_cast<uint64_t>(a);
}
inline int64_t SToNs(double t_s) {
  return static_cast<int64_t>(t_s * kNsPerS + (t_s >= 0 ? 0.5 : -0.5));
}

}  // namespace headway

#endif  // HEADWAY_CORE_TYPES_H_
