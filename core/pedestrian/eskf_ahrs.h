// Error-state (multiplicative) Kalman filter AHRS, beside Madgwick's design
// (docs/heading.md compares them on the Inria walks).
//
// State: the attitude q (device -> ENU, magnetic north) and the gyro bias b;
// error state: a rotation vector dtheta in the device frame
// (q_true = q * Exp(dtheta)) and db, with covariance P (6 x 6). The gyro is
// integrated every sample; the covariance is propagated and the
// measurements applied every `update_interval_s`:
// - gravity: a / |a| against R^T e_z, with a noise that grows with how far
//   |a| is from g (walking accelerations);
// - heading only from the magnetometer: the field's azimuth in the
//   estimated frame (a disturbed field's dip does not enter; its azimuth
//   moves the tilt only through the covariance's tilt-yaw terms), gated by
//   the innovation's own uncertainty and by the |B| / dip reference Madgwick
//   uses (AcceptField).
// While the field is refused the yaw variance grows with the gyro noise and
// the bias uncertainty, so the gate widens; it widens slowly at these noise
// levels, so a gate refusing for recovery_s reopens the yaw variance (as
// after a start or a time gap). Gyro bias is observable through both
// updates while walking.
#ifndef HEADWAY_CORE_PEDESTRIAN_ESKF_AHRS_H_
#define HEADWAY_CORE_PEDESTRIAN_ESKF_AHRS_H_

#include <cstdint>
#include <optional>
#include <string>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/types.h"

namespace headway {

struct EskfSettings {
  // Noise densities and gates; defaults tuned on Inria walker Guillaume
  // (docs/heading.md), as Madgwick's were.
  double gyro_noise_rad_per_sqrt_s = 0.005;  // angle random walk (and model error)
  double bias_walk_radps_per_sqrt_s = 2e-4;  // gyro bias random walk
  double initial_bias_sigma_radps = 0.02;    // at start
  // After the TRIAD start: the field may not be calibrated yet.
  double initial_yaw_sigma_rad = 1.5;
  double initial_tilt_sigma_rad = 0.1;
  double accel_sigma = 0.3;            // of a / |a| when |a| = g, dimensionless
  double accel_sigma_per_g = 2.0;      // added per unit of | |a| / g - 1 |
  double mag_heading_sigma_rad = 0.5;  // of the field's azimuth (indoor fields wander)
  double mag_gate_sigma = 3.0;         // innovation gate, standard deviations
  double min_horizontal_field = 0.2;   // of |B|: below, the azimuth is noise
  double update_interval_s = 0.04;     // measurement updates at <= 25 Hz
  // The |B| / dip reference, as in MadgwickSettings; recovery_s also
  // bounds how long the innovation gates may refuse the field or gravity.
  bool magnetic_rejection = true;
  double magnitude_rejection = 0.2;
  double dip_rejection_deg = 15.0;
  double reference_tau_s = 30.0;
  double recovery_s = 20.0;
  double max_dt_s = 0.5;

  bool IsValid(std::string* error) const;
};

class EskfAhrs {
 public:
  explicit EskfAhrs(const EskfSettings& settings = {});

  // As MadgwickAhrs::Update: one merged sample, calibrated magnetometer.
  void Update(const ImuSample& sample);
  // The magnetometer calibration moved by `change_ut`: the field reference
  // becomes `fitted` (as MadgwickAhrs's) and, after a large change, the yaw
  // variance reopens.
  // (`first_reading_ut` is not used: a large first calibration reopens the
  // yaw variance like any large change.)
  void OnMagnetometerRecalibrated(int64_t t_ns, double change_ut,
                                  const std::optional<FieldReference>& fitted = std::nullopt,
                                  const Eigen::Vector3d* first_reading_ut = nullptr);

  const Eigen::Quaterniond& attitude() const { return q_; }
  const Eigen::Vector3d& gyro_bias_radps() const { return bias_; }
  const AhrsDiagnostics& diagnostics() const { return diag_; }

 private:
  using Matrix6d = Eigen::Matrix<double, 6, 6>;
  // Attitude covariance (device frame) of a start, for the device-frame
  // vertical `up`, and its yaw part alone.
  Eigen::Matrix3d StartAttitudeCovariance(const Eigen::Vector3d& up) const;
  Eigen::Matrix3d YawVariance(const Eigen::Vector3d& up) const;
  void Propagate();
  void UpdateGravity(const Eigen::Vector3d& acc, double update_dt_s);
  void UpdateHeading(const Eigen::Vector3d& mag, double dt);
  void Correct(const Eigen::Matrix<double, 6, 1>& dx);

  EskfSettings s_;
  Eigen::Quaterniond q_ = Eigen::Quaterniond::Identity();
  Eigen::Vector3d bias_ = Eigen::Vector3d::Zero();
  Matrix6d p_ = Matrix6d::Zero();
  // Since the last covariance propagation: body rotation and time.
  Eigen::Quaterniond dq_ = Eigen::Quaterniond::Identity();
  double pending_s_ = 0;
  int64_t last_t_ns_ = 0;
  double rejected_for_s_ = 0;  // by the |B| / dip reference
  double gated_for_s_ = 0;     // by the innovation gate
  double gravity_gated_for_s_ = 0;
  AhrsDiagnostics diag_;
};

}  // namespace headway

#endif  // HEADWAY_CORE_PEDESTRIAN_ESKF_AHRS_H_
