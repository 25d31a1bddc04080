#include "core/pedestrian/eskf_ahrs.h"

#include <algorithm>
#include <cmath>

#include "core/geometry.h"

namespace headway {
namespace {

constexpr double kG = 9.81;
constexpr double kChi2Gravity = 16.27;  // 3 dof, 0.999

Eigen::Quaterniond Exp(const Eigen::Vector3d& v) {
  const double a = v.norm();
  if (a < 1e-9) return Eigen::Quaterniond(1, v.x() / 2, v.y() / 2, v.z() / 2).normalized();
  const Eigen::Vector3d u = v / a * std::sin(a / 2);
  return Eigen::Quaterniond(std::cos(a / 2), u.x(), u.y(), u.z());
}

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

}  // namespace

bool EskfSettings::IsValid(std::string* error) const {
  if (!(gyro_noise_rad_per_sqrt_s > 0 && bias_walk_radps_per_sqrt_s >= 0 &&
        initial_bias_sigma_radps >= 0)) {
    *error = "gyro_noise_rad_per_sqrt_s must be > 0, the bias sigmas >= 0";
  } else if (!(initial_yaw_sigma_rad > 0 && initial_tilt_sigma_rad > 0)) {
    *error = "initial_yaw_sigma_rad and initial_tilt_sigma_rad must be > 0";
  } else if (!(accel_sigma > 0 && accel_sigma_per_g >= 0 && mag_heading_sigma_rad > 0)) {
    *error = "accel_sigma and mag_heading_sigma_rad must be > 0, accel_sigma_per_g >= 0";
  } else if (!(mag_gate_sigma > 0 && min_horizontal_field >= 0 && min_horizontal_field < 1)) {
    *error = "mag_gate_sigma must be > 0 and min_horizontal_field in [0, 1)";
  } else if (!(update_interval_s >= 0 && update_interval_s < 1 && max_dt_s > 0)) {
    *error = "update_interval_s must be in [0, 1) s and max_dt_s > 0";
  } else if (!(magnitude_rejection > 0 && dip_rejection_deg > 0 && reference_tau_s > 0 &&
               recovery_s > 0)) {
    *error = "magnitude_rejection, dip_rejection_deg, reference_tau_s, recovery_s must be > 0";
  } else {
    return true;
  }
  return false;
}

EskfAhrs::EskfAhrs(const EskfSettings& settings) : s_(settings) {}

Eigen::Matrix3d EskfAhrs::StartAttitudeCovariance(const Eigen::Vector3d& up) const {
  const double tilt2 = s_.initial_tilt_sigma_rad * s_.initial_tilt_sigma_rad;
  return tilt2 * Eigen::Matrix3d::Identity() + (YawVariance(up) - tilt2 * up * up.transpose());
}

Eigen::Matrix3d EskfAhrs::YawVariance(const Eigen::Vector3d& up) const {
  return s_.initial_yaw_sigma_rad * s_.initial_yaw_sigma_rad * up * up.transpose();
}

void EskfAhrs::Update(const ImuSample& sample) {
  if (!sample.has_accel || !sample.has_gyro) return;
  const Eigen::Vector3d& acc = sample.accel_mps2;
  const Eigen::Vector3d* mag = UsableField(sample);
  if (!diag_.initialised) {
    if (acc.norm() < 1e-3) return;
    q_ = TriadAttitude(acc, mag);
    p_.setZero();
    p_.topLeftCorner<3, 3>() = StartAttitudeCovariance(acc.normalized());
    p_.bottomRightCorner<3, 3>() =
        s_.initial_bias_sigma_radps * s_.initial_bias_sigma_radps * Eigen::Matrix3d::Identity();
    diag_.reference_field_ut = 0;  // the first reading sets it
    last_t_ns_ = sample.t_ns;
    diag_.initialised = true;
    return;
  }
  double dt = NsToS(sample.t_ns - last_t_ns_);
  last_t_ns_ = sample.t_ns;
  if (!(dt > 0)) return;
  if (dt > s_.max_dt_s) {
    // A gap: the attitude is not known any better than at a start.
    dt = s_.max_dt_s;
    p_.topLeftCorner<3, 3>() += StartAttitudeCovariance(q_.conjugate() * Eigen::Vector3d::UnitZ());
  }
  const Eigen::Quaterniond step = Exp((sample.gyro_radps - bias_) * dt);
  q_ = (q_ * step).normalized();
  dq_ = dq_ * step;
  pending_s_ += dt;
  if (pending_s_ < s_.update_interval_s) return;
  const double interval_s = pending_s_;
  Propagate();
  UpdateGravity(acc, interval_s);
  diag_.magnetic_rejected = false;
  if (mag) UpdateHeading(*mag, interval_s);
}

void EskfAhrs::Propagate() {
  // dtheta' = dR^T dtheta - T db over the interval (bias held constant).
  Matrix6d f = Matrix6d::Identity();
  f.topLeftCorner<3, 3>() = dq_.toRotationMatrix().transpose();
  f.topRightCorner<3, 3>() = -pending_s_ * Eigen::Matrix3d::Identity();
  p_ = f * p_ * f.transpose();
  p_.topLeftCorner<3, 3>().diagonal().array() +=
      s_.gyro_noise_rad_per_sqrt_s * s_.gyro_noise_rad_per_sqrt_s * pending_s_;
  p_.bottomRightCorner<3, 3>().diagonal().array() +=
      s_.bias_walk_radps_per_sqrt_s * s_.bias_walk_radps_per_sqrt_s * pending_s_;
  dq_.setIdentity();
  pending_s_ = 0;
}

void EskfAhrs::Correct(const Eigen::Matrix<double, 6, 1>& dx) {
  q_ = (q_ * Exp(dx.head<3>())).normalized();
  bias_ += dx.tail<3>();
  p_ = 0.5 * (p_ + p_.transpose());
}

void EskfAhrs::UpdateGravity(const Eigen::Vector3d& acc, double update_dt_s) {
  const double n = acc.norm();
  diag_.accel_rejected = n < 1e-3;
  if (diag_.accel_rejected) return;
  const Eigen::Vector3d h = q_.conjugate() * Eigen::Vector3d::UnitZ();  // device-frame up
  const Eigen::Vector3d nu = acc / n - h;
  Eigen::Matrix<double, 3, 6> hm = Eigen::Matrix<double, 3, 6>::Zero();
  hm.leftCols<3>() = Skew(h);
  const double sigma = s_.accel_sigma + s_.accel_sigma_per_g * std::abs(n / kG - 1);
  const Eigen::Matrix3d s = hm * p_ * hm.transpose() + sigma * sigma * Eigen::Matrix3d::Identity();
  const Eigen::Matrix3d s_inv = s.inverse();
  if (nu.dot(s_inv * nu) > kChi2Gravity) {
    diag_.accel_rejected = true;  // far from what the gyro says: a jolt
    gravity_gated_for_s_ += update_dt_s;
    if (gravity_gated_for_s_ >= s_.recovery_s) {
      // Refused for long: the attitude is what is wrong, not every reading;
      // it is taken as unknown (1.5 rad) and gravity and the field decide.
      constexpr double kUnknownRad = 1.5;
      p_.topLeftCorner<3, 3>() = kUnknownRad * kUnknownRad * Eigen::Matrix3d::Identity();
      gravity_gated_for_s_ = 0;
      ++diag_.recoveries;
    }
    return;
  }
  gravity_gated_for_s_ = 0;
  const Eigen::Matrix<double, 6, 3> k = p_ * hm.transpose() * s_inv;
  p_ = (Matrix6d::Identity() - k * hm) * p_;
  Correct(k * nu);
}

void EskfAhrs::UpdateHeading(const Eigen::Vector3d& mag, double dt) {
  const Eigen::Vector3d up = q_.conjugate() * Eigen::Vector3d::UnitZ();
  const FieldGate gate{s_.magnetic_rejection, s_.magnitude_rejection, s_.dip_rejection_deg,
                       s_.reference_tau_s, s_.recovery_s};
  const Eigen::Vector3d m_enu = q_ * mag;
  const double horizontal = std::hypot(m_enu.x(), m_enu.y());
  const double mag_norm = mag.norm();
  bool ok = AcceptField(gate, mag, mag_norm, up, dt, &rejected_for_s_, &diag_) &&
            horizontal >= s_.min_horizontal_field * mag_norm;
  if (ok) {
    // The field's azimuth in the estimated frame is the yaw error (about
    // ENU z, clockwise): alpha = up_device . dtheta.
    const double alpha = HeadingOf(m_enu.x(), m_enu.y());
    Eigen::Matrix<double, 1, 6> hm = Eigen::Matrix<double, 1, 6>::Zero();
    hm.leftCols<3>() = up.transpose();
    const double s =
        (hm * p_ * hm.transpose())(0, 0) + s_.mag_heading_sigma_rad * s_.mag_heading_sigma_rad;
    ok = alpha * alpha <= s_.mag_gate_sigma * s_.mag_gate_sigma * s;
    gated_for_s_ = ok ? 0 : gated_for_s_ + dt;
    if (gated_for_s_ >= s_.recovery_s) {
      // The field has disagreed with a confident heading for long: the
      // heading is what is wrong (a bad start or calibration).
      p_.topLeftCorner<3, 3>() += YawVariance(up);
      gated_for_s_ = 0;
      ++diag_.recoveries;
    }
    if (ok) {
      const Eigen::Matrix<double, 6, 1> k = p_ * hm.transpose() / s;
      p_ = (Matrix6d::Identity() - k * hm) * p_;
      Correct(k * alpha);
    }
  }
  diag_.magnetic_rejected = !ok;
  ++(ok ? diag_.mag_updates : diag_.mag_rejections);
}

void EskfAhrs::OnMagnetometerRecalibrated(int64_t /*t_ns*/, double change_ut,
                                          const std::optional<FieldReference>& fitted,
                                          const Eigen::Vector3d* /*first_reading_ut*/) {
  SetFieldReference(fitted, &diag_);
  rejected_for_s_ = 0;
  if (change_ut > kLargeRecalibrationUt && diag_.initialised) {
    p_.topLeftCorner<3, 3>() += YawVariance(q_.conjugate() * Eigen::Vector3d::UnitZ());
  }
}

}  // namespace headway
