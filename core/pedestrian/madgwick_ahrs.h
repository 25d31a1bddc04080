// Madgwick's MARG orientation filter (S. Madgwick, "An efficient orientation
// filter for inertial and inertial/magnetic sensor arrays", 2010; paper ref.
// [38]): gradient-descent correction of the integrated gyroscope towards
// gravity and the magnetic field, with gyroscope bias drift compensation
// (zeta) and magnetic distortion compensation (the reference field is
// re-derived each step from the measured one, so only its inclination
// matters). Added for indoor use: magnetometer updates are rejected while
// |B| or the dip angle departs from the learnt reference (the filter then
// coasts on the gyroscope), flagged in diagnostics().
//
// Frames: estimates device -> ENU (x east, y magnetic north, z up) from
// accelerometer (m/s^2), gyroscope (rad/s) and calibrated magnetometer (uT).
// Time steps come from the sample timestamps.
#ifndef HEADWAY_CORE_PEDESTRIAN_MADGWICK_AHRS_H_
#define HEADWAY_CORE_PEDESTRIAN_MADGWICK_AHRS_H_

#include <cstdint>
#include <optional>
#include <string>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "core/calib/online_mag_calibration.h"
#include "core/state_io.h"
#include "core/types.h"

namespace headway {

struct MadgwickSettings {
  double beta = 0.1;          // gradient step gain, rad/s
  double zeta = 0.004;        // gyro bias drift gain, rad/s^2
  double initial_beta = 2.0;  // gain during start-up, rad/s
  double startup_s = 3.0;     // seconds of initial_beta
  // Time constant of the gravity the gyro carries (the accelerometer
  // low-passed in a frame the gyro keeps still), used where a start-up
  // would otherwise follow a swinging arm: the tilt at a first calibration
  // and the start-up it runs, s. 0: the raw accelerometer there too.
  double gravity_tau_s = 1.0;
  // Accelerometer updates are skipped when |a| departs from g by more than
  // this (strong linear acceleration), m/s^2. 0 disables the check.
  double accel_rejection_mps2 = 0.0;
  // Magnetic rejection: skip the magnetometer while |B| differs from the
  // reference by more than this fraction, or the dip angle by more than
  // dip_rejection_deg. The reference adapts with time constant
  // reference_tau_s while accepted; after recovery_s of continuous
  // rejection the current field becomes the new reference.
  bool magnetic_rejection = true;
  double magnitude_rejection = 0.2;  // dimensionless
  double dip_rejection_deg = 15.0;   // deg
  double reference_tau_s = 30.0;     // s
  double recovery_s = 20.0;          // s
  double max_dt_s = 0.5;             // larger gaps restart the integration step

  bool IsValid(std::string* error) const;
};

struct AhrsDiagnostics {
  bool initialised = false;
  bool magnetic_rejected = false;  // last update skipped the magnetometer
  bool accel_rejected = false;     // last update skipped the accelerometer
  double reference_field_ut = 0;
  double reference_dip_deg = 0;
  int64_t mag_updates = 0, mag_rejections = 0, recoveries = 0;
};

// Shared by the AHRS designs.
// The sample's magnetometer reading, or null when it has none (or all zero).
inline const Eigen::Vector3d* UsableField(const ImuSample& sample) {
  return sample.has_mag && sample.mag_ut.norm() > 1e-6 ? &sample.mag_ut : nullptr;
}
// Device -> ENU attitude by TRIAD: up from the accelerometer, north from the
// horizontal part of the field (or the device +y axis without one).
Eigen::Quaterniond TriadAttitude(const Eigen::Vector3d& accel, const Eigen::Vector3d* mag);
// A recalibration that moves the readings by more than this (a first
// calibration, a stale offset replaced) reopens the heading: the start-up
// gain (Madgwick) or the yaw variance (ESKF), uT.
constexpr double kLargeRecalibrationUt = 10;
// What a recalibration tells the rejection about the field: the fit's |B|
// and dip (deg, positive pointing down), over the whole buffer of readings.
struct FieldReference {
  double field_ut = 0;
  double dip_deg = 0;
};
// The reference a chain's online fit gives: nullopt before its first fit,
// and for a fit that never had a vertical (no site field and no reading
// with the AHRS's vertical: its B_up exactly 0).
std::optional<FieldReference> FittedFieldReference(const calib::MagCalibrationChain& chain);
// A recalibration's reference for AcceptField (without `fitted`, the next
// reading sets it).
void SetFieldReference(const std::optional<FieldReference>& fitted, AhrsDiagnostics* diag);

// Magnetic rejection: whether reading m (uT) agrees with the field
// reference in `diag` (|B| within `magnitude_rejection`, dip within
// `dip_rejection_deg`, the dip against the filter's vertical `up`); the
// reference adapts while readings agree, and after `recovery_s` of
// disagreement the current field becomes the reference. The first reading
// sets it. m_norm_ut is |m| (the caller has it); m must not be zero
// (UsableField).
struct FieldGate {
  bool enabled = true;
  double magnitude_rejection = 0.2, dip_rejection_deg = 15, reference_tau_s = 30, recovery_s = 20;
};
bool AcceptField(const FieldGate& gate, const Eigen::Vector3d& m, double m_norm_ut,
                 const Eigen::Vector3d& up, double dt, double* rejected_for_s,
                 AhrsDiagnostics* diag);

class MadgwickAhrs {
 public:
  explicit MadgwickAhrs(const MadgwickSettings& settings = {});

  // Feeds one merged sample; mag_ut must already be calibrated (or absent).
  // Samples without accel or gyro are ignored.
  void Update(const ImuSample& sample);

  // The magnetometer calibration moved by `change_ut`: the field reference
  // becomes `fitted` (the fit's field; without one, the next reading), and
  // after a large change (kLargeRecalibrationUt) the start-up gain runs again so the heading
  // converges in seconds. `first_reading_ut` (calibrated): given when no
  // offset was in use before this one, as for a phone's raw readings; after
  // a large change the yaw those readings gave says nothing (a Nexus 5 has
  // ~400 uT of hard iron), so it is taken from this reading at once. The
  // tilt is taken first from the gravity the gyro carries (gravity_tau_s),
  // which also steers the start-up that follows. The tilt is set even when
  // the reading is too near the vertical to give a yaw.
  void OnMagnetometerRecalibrated(int64_t t_ns, double change_ut,
                                  const std::optional<FieldReference>& fitted = std::nullopt,
                                  const Eigen::Vector3d* first_reading_ut = nullptr);

  // Device -> ENU (magnetic north) attitude.
  const Eigen::Quaterniond& attitude() const { return q_; }
  const Eigen::Vector3d& gyro_bias_radps() const { return bias_; }
  const AhrsDiagnostics& diagnostics() const { return diag_; }
  // Snapshot support: the mutable state (settings are not included).
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);
  // The carried gravity, written after SaveState's fields (a snapshot tail:
  // snapshots from before it load without it).
  void SaveGravityState(StateWriter* w) const;
  void LoadGravityState(StateReader* r);

 private:
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  void Initialise(const Eigen::Vector3d& a, const Eigen::Vector3d* m);
  // The carried gravity is kept within 2 g (a fast spin lengthens it).
  void BoundGravity();
  // Long enough (> 1 m/s^2) for its direction to be the vertical's.
  bool GravityHasDirection() const { return gravity_.squaredNorm() > 1; }

  MadgwickSettings s_;
  Eigen::Quaterniond q_ = Eigen::Quaterniond::Identity();
  Eigen::Vector3d bias_ = Eigen::Vector3d::Zero();
  int64_t last_t_ns_ = 0;
  int64_t start_t_ns_ = 0;
  double rejected_for_s_ = 0;
  AhrsDiagnostics diag_;
  // The accelerometer low-passed in the device frame, turned by the gyro
  // (m/s^2). Kept until the first recalibration (for a stream that never
  // recalibrates, the whole session), and through the start-up that a first
  // calibration runs.
  Eigen::Vector3d gravity_ = Eigen::Vector3d::Zero();
  bool recalibrated_ = false;     // a recalibration has happened
  bool gravity_startup_ = false;  // this start-up is a first calibration's
};

// Sample `s` through `chain` for `ahrs`'s next update (either AHRS design):
// the gyro (less the AHRS's bias) feeds the online fit's rotations, the
// magnetometer reading is calibrated, the AHRS's vertical feeds the fit, and
// a moved offset makes the AHRS re-learn its field reference.
template <typename Ahrs>
void CalibrateForAhrs(ImuSample* s, calib::MagCalibrationChain* chain, Ahrs* ahrs) {
  if (s->has_gyro) chain->AddGyro(s->t_ns, s->gyro_radps - ahrs->gyro_bias_radps());
  if (!s->has_mag) return;
  const Eigen::Vector3d up =
      ahrs->diagnostics().initialised
          ? Eigen::Vector3d(ahrs->attitude().conjugate() * Eigen::Vector3d::UnitZ())
          : Eigen::Vector3d::Zero();
  double moved_ut = 0;
  const bool calibrated = chain->calibrated();
  s->mag_ut = chain->Apply(s->t_ns, s->mag_ut, up, &moved_ut);
  if (moved_ut > 0)
    ahrs->OnMagnetometerRecalibrated(s->t_ns, moved_ut, FittedFieldReference(*chain),
                                     calibrated ? nullptr : &s->mag_ut);
}

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_MADGWICK_AHRS_H_
