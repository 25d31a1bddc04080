#include "core/pedestrian/madgwick_ahrs.h"

#include <algorithm>
#include <cmath>

#include "core/geometry.h"

namespace headway {
namespace {
constexpr double kG = 9.81;
// The carried gravity's bound, m/s^2 (MadgwickAhrs::BoundGravity).
constexpr double kMaxGravity = 2 * kG;
}  // namespace

bool MadgwickSettings::IsValid(std::string* error) const {
  if (!(beta >= 0 && beta < 10)) {
    *error = "beta must be in [0, 10) rad/s";
  } else if (!(zeta >= 0 && zeta < 1)) {
    *error = "zeta must be in [0, 1) rad/s^2";
  } else if (!(initial_beta >= beta)) {
    *error = "initial_beta must be >= beta";
  } else if (!(startup_s >= 0)) {
    *error = "startup_s must be >= 0";
  } else if (!(gravity_tau_s >= 0 && gravity_tau_s <= 10)) {
    *error = "gravity_tau_s must be in [0, 10] s";
  } else if (!(magnitude_rejection > 0 && dip_rejection_deg > 0)) {
    *error = "magnitude_rejection and dip_rejection_deg must be > 0";
  } else if (!(reference_tau_s > 0 && recovery_s > 0 && max_dt_s > 0)) {
    *error = "reference_tau_s, recovery_s and max_dt_s must be > 0";
  } else {
    return true;
  }
  return false;
}

MadgwickAhrs::MadgwickAhrs(const MadgwickSettings& settings) : s_(settings) {}

Eigen::Quaterniond TriadAttitude(const Eigen::Vector3d& accel, const Eigen::Vector3d* mag) {
  const Eigen::Vector3d up = accel.normalized();
  Eigen::Vector3d north_ref = mag ? *mag : Eigen::Vector3d::UnitY();
  Eigen::Vector3d east = north_ref.cross(up);
  if (east.norm() < 1e-6) east = Eigen::Vector3d::UnitX().cross(up);
  east.normalize();
  const Eigen::Vector3d north = up.cross(east);
  Eigen::Matrix3d r;  // rows: ENU axes in device coordinates -> R^T
  r.row(0) = east;
  r.row(1) = north;
  r.row(2) = up;
  return Eigen::Quaterniond(r).normalized();  // device -> ENU
}

bool AcceptField(const FieldGate& gate, const Eigen::Vector3d& m, double m_norm_ut,
                 const Eigen::Vector3d& up, double dt, double* rejected_for_s,
                 AhrsDiagnostics* diag) {
  const double mag = m_norm_ut;
  const double dip = std::asin(std::clamp(-m.dot(up) / mag, -1.0, 1.0)) * kDegPerRad;
  if (diag->reference_field_ut <= 0) {
    diag->reference_field_ut = mag;
    diag->reference_dip_deg = dip;
  }
  if (!gate.enabled) return true;
  const bool ok = std::abs(mag - diag->reference_field_ut) <=
                      gate.magnitude_rejection * diag->reference_field_ut &&
                  std::abs(dip - diag->reference_dip_deg) <= gate.dip_rejection_deg;
  if (ok) {
    *rejected_for_s = 0;
    const double w = std::min(1.0, dt / gate.reference_tau_s);
    diag->reference_field_ut += w * (mag - diag->reference_field_ut);
    diag->reference_dip_deg += w * (dip - diag->reference_dip_deg);
    return true;
  }
  *rejected_for_s += dt;
  if (*rejected_for_s >= gate.recovery_s) {
    // Persistently different field: assume the reference was wrong.
    diag->reference_field_ut = mag;
    diag->reference_dip_deg = dip;
    *rejected_for_s = 0;
    ++diag->recoveries;
    return true;
  }
  return false;
}

void MadgwickAhrs::Initialise(const Eigen::Vector3d& a, const Eigen::Vector3d* m) {
  q_ = TriadAttitude(a, m);
  gravity_ = a;
  BoundGravity();
  if (m) {
    const Eigen::Vector3d up = a.normalized();
    diag_.reference_field_ut = m->norm();
    diag_.reference_dip_deg =
        std::asin(std::clamp(-m->normalized().dot(up), -1.0, 1.0)) * kDegPerRad;
  }
  diag_.initialised = true;
}

std::optional<FieldReference> FittedFieldReference(const calib::MagCalibrationChain& chain) {
  const calib::OnlineMagQuality& q = chain.online().quality();
  // (A vertical of exactly 0: without a site field, the fit never had the
  // AHRS's vertical to fit it with.)
  if (!(q.field_ut > 0) || !(std::abs(q.vertical_ut) <= q.field_ut) || q.vertical_ut == 0)
    return std::nullopt;
  return FieldReference{q.field_ut, std::asin(-q.vertical_ut / q.field_ut) * kDegPerRad};
}

void SetFieldReference(const std::optional<FieldReference>& fitted, AhrsDiagnostics* diag) {
  // One reading is a poor reference: its dip is taken against the
  // filter's vertical at that moment, and after a first calibration that
  // vertical can be tens of degrees off (a swinging arm), which then
  // rejects every right reading until the recovery.
  diag->reference_field_ut = fitted ? fitted->field_ut : 0;  // 0: the next reading sets it
  diag->reference_dip_deg = fitted ? fitted->dip_deg : 0;
}

void MadgwickAhrs::OnMagnetometerRecalibrated(int64_t t_ns, double change_ut,
                                              const std::optional<FieldReference>& fitted,
                                              const Eigen::Vector3d* first_reading_ut) {
  SetFieldReference(fitted, &diag_);
  rejected_for_s_ = 0;
  recalibrated_ = true;
  gravity_startup_ = false;
  if (change_ut > kLargeRecalibrationUt && diag_.initialised) start_t_ns_ = t_ns;
  if (first_reading_ut != nullptr && change_ut > kLargeRecalibrationUt && diag_.initialised) {
    // The start-up's gain has been following the accelerometer, which a
    // swinging arm turns by ~20 deg: the tilt comes from the carried
    // gravity instead, and so does the start-up now beginning.
    if (s_.gravity_tau_s > 0 && GravityHasDirection()) {
      const Eigen::Vector3d up = q_.conjugate() * Eigen::Vector3d::UnitZ();
      q_ = (q_ * Eigen::Quaterniond::FromTwoVectors(gravity_.normalized(), up)).normalized();
      gravity_startup_ = true;
    }
    // Turn about the vertical until the reading's horizontal part points
    // to magnetic north (ENU +y). Not from a near-vertical reading (its
    // azimuth is noise). The reading is not gated: the yaw it replaces came
    // from raw readings (gated against the fit's field, the tuning walker's
    // first walk lost the turn: docs/heading.md).
    const Eigen::Vector3d h = q_ * *first_reading_ut;
    if (std::hypot(h.x(), h.y()) > 0.1 * h.norm()) {
      const double azimuth = std::atan2(h.x(), h.y());  // clockwise from north
      q_ = (Eigen::Quaterniond(Eigen::AngleAxisd(azimuth, Eigen::Vector3d::UnitZ())) * q_)
               .normalized();
    }
  }
}

void MadgwickAhrs::Update(const ImuSample& sample) {
  if (!sample.has_accel || !sample.has_gyro) return;
  const Eigen::Vector3d& acc = sample.accel_mps2;
  const Eigen::Vector3d* mag = UsableField(sample);
  if (!diag_.initialised) {
    if (acc.norm() < 1e-3) return;
    Initialise(acc, mag);
    last_t_ns_ = start_t_ns_ = sample.t_ns;
    return;
  }
  double dt = NsToS(sample.t_ns - last_t_ns_);
  last_t_ns_ = sample.t_ns;
  if (!(dt > 0)) return;
  if (dt > s_.max_dt_s) dt = s_.max_dt_s;  // a gap: integrate a bounded step

  const bool startup = NsToS(sample.t_ns - start_t_ns_) < s_.startup_s;
  const double beta = startup ? s_.initial_beta : s_.beta;
  gravity_startup_ = gravity_startup_ && startup;
  const double acc_norm = acc.norm();
  diag_.accel_rejected = acc_norm < 1e-3 || (s_.accel_rejection_mps2 > 0 &&
                                             std::abs(acc_norm - kG) > s_.accel_rejection_mps2);
  if (s_.gravity_tau_s > 0 && (!recalibrated_ || gravity_startup_)) {
    // A vector fixed in the world turns by -omega in the device frame.
    gravity_ -= (sample.gyro_radps - bias_).cross(gravity_) * dt;
    if (!diag_.accel_rejected) gravity_ += std::min(1.0, dt / s_.gravity_tau_s) * (acc - gravity_);
    // The first-order turn lengthens it by sqrt(1 + (|omega| dt)^2), which
    // the low-pass outweighs below sqrt(2 / (tau dt)) (14 rad/s at the
    // default 1 s and 100 Hz); a faster spin (or an absurd gyro) must not
    // grow it without bound. (Renormalising at every sample cost two square
    // roots, ~25 ns.)
    BoundGravity();
  }
  const double w = q_.w(), x = q_.x(), y = q_.y(), z = q_.z();
  Eigen::Vector4d grad = Eigen::Vector4d::Zero();  // d/d(w, x, y, z)

  if (!diag_.accel_rejected) {
    const Eigen::Vector3d a = gravity_startup_ && GravityHasDirection()
                                  ? Eigen::Vector3d(gravity_.normalized())
                                  : Eigen::Vector3d(acc * (1 / acc_norm));
    // f_g = R^T [0 0 1] - a; R^T [0 0 1] is also the filter's own vertical
    // for the dip test below.
    const Eigen::Vector3d up(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y));
    const Eigen::Vector3d f = up - a;
    Eigen::Matrix<double, 3, 4> j;
    j << -2 * y, 2 * z, -2 * w, 2 * x,  //
        2 * x, 2 * w, 2 * z, 2 * y,     //
        0, -4 * x, -4 * y, 0;
    grad += j.transpose() * f;

    diag_.magnetic_rejected = false;
    if (mag != nullptr) {
      // Dip against the filter's own vertical: the raw accelerometer is
      // corrupted by arm swing and running.
      const FieldGate gate{s_.magnetic_rejection, s_.magnitude_rejection, s_.dip_rejection_deg,
                           s_.reference_tau_s, s_.recovery_s};
      const double mag_norm = mag->norm();
      if (AcceptField(gate, *mag, mag_norm, up, dt, &rejected_for_s_, &diag_)) {
        ++diag_.mag_updates;
        const Eigen::Vector3d m = *mag * (1 / mag_norm);
        // Distortion compensation: the reference field has the measured
        // inclination, pointing north: b = [0, |h_xy|, h_z], h = R m, with
        // R's rows from the same products as `up` (its last row).
        const Eigen::Vector3d h((1 - 2 * (y * y + z * z)) * m.x() + 2 * (x * y - w * z) * m.y() +
                                    2 * (x * z + w * y) * m.z(),
                                2 * (x * y + w * z) * m.x() + (1 - 2 * (x * x + z * z)) * m.y() +
                                    2 * (y * z - w * x) * m.z(),
                                up.dot(m));
        const double by = std::sqrt(h.x() * h.x() + h.y() * h.y()), bz = h.z();  // |h| = 1
        const Eigen::Vector3d fb(by * 2 * (x * y + w * z) + bz * 2 * (x * z - w * y) - m.x(),
                                 by * (1 - 2 * (x * x + z * z)) + bz * 2 * (y * z + w * x) - m.y(),
                                 by * 2 * (y * z - w * x) + bz * (1 - 2 * (x * x + y * y)) - m.z());
        Eigen::Matrix<double, 3, 4> jb;
        jb << 2 * by * z - 2 * bz * y, 2 * by * y + 2 * bz * z, 2 * by * x - 2 * bz * w,
            2 * by * w + 2 * bz * x,                                                     //
            2 * bz * x, -4 * by * x + 2 * bz * w, 2 * bz * z, -4 * by * z + 2 * bz * y,  //
            -2 * by * x, -2 * by * w - 4 * bz * x, 2 * by * z - 4 * bz * y, 2 * by * y;
        grad += jb.transpose() * fb;
      } else {
        diag_.magnetic_rejected = true;
        ++diag_.mag_rejections;
      }
    }
  }

  Eigen::Quaterniond grad_q(grad(0), grad(1), grad(2), grad(3));
  const double gn = grad.norm();
  if (gn > 0) {
    grad_q.coeffs() *= 1 / gn;  // one division, not four
    // Bias drift compensation: the correction expressed as a body rate.
    const Eigen::Quaterniond err = q_.conjugate() * grad_q;
    bias_ += s_.zeta * 2.0 * err.vec() * dt;
  }
  const Eigen::Vector3d omega = sample.gyro_radps - bias_;
  Eigen::Quaterniond q_dot = q_ * Eigen::Quaterniond(0, omega.x(), omega.y(), omega.z());
  q_dot.coeffs() *= 0.5;
  if (gn > 0) q_dot.coeffs() -= beta * grad_q.coeffs();
  q_.coeffs() += q_dot.coeffs() * dt;
  q_.coeffs() *= 1 / q_.coeffs().norm();
}

}  // namespace headway

namespace headway {

template <typename Self, typename Archive>
void MadgwickAhrs::Serialize(Self& self, Archive& a) {
  a(self.q_, self.bias_, self.last_t_ns_, self.start_t_ns_, self.rejected_for_s_,
    self.diag_.initialised, self.diag_.magnetic_rejected, self.diag_.accel_rejected,
    self.diag_.reference_field_ut, self.diag_.reference_dip_deg, self.diag_.mag_updates,
    self.diag_.mag_rejections, self.diag_.recoveries);
}

void MadgwickAhrs::BoundGravity() {
  if (gravity_.squaredNorm() > kMaxGravity * kMaxGravity) gravity_ *= kMaxGravity / gravity_.norm();
}

void MadgwickAhrs::SaveState(StateWriter* w) const { Serialize(*this, *w); }
void MadgwickAhrs::SaveGravityState(StateWriter* w) const {
  (*w)(gravity_, recalibrated_, gravity_startup_);
}
void MadgwickAhrs::LoadGravityState(StateReader* r) {
  (*r)(gravity_, recalibrated_, gravity_startup_);
  // Within the 2 g that Update and Initialise keep it to; a start-up is
  // steered by it only after a recalibration.
  r->Require(gravity_.allFinite() && gravity_.norm() <= 1.0001 * kMaxGravity &&
             (!gravity_startup_ || recalibrated_));
}
void MadgwickAhrs::LoadState(StateReader* r) {
  Serialize(*this, *r);
  // A snapshot from before the carried gravity: the filter's own vertical
  // (LoadGravityState replaces it when the snapshot has one).
  gravity_ = diag_.initialised ? Eigen::Vector3d(kG * (q_.conjugate() * Eigen::Vector3d::UnitZ()))
                               : Eigen::Vector3d::Zero();
  recalibrated_ = gravity_startup_ = false;
  // A damaged attitude would turn every later estimate into NaN: a unit
  // quaternion (it is renormalised at every update), a plausible gyro bias.
  r->Require(std::abs(q_.norm() - 1) < 1e-6 && bias_.allFinite() && bias_.norm() < 10 &&
             std::isfinite(rejected_for_s_) && rejected_for_s_ >= 0 &&
             std::isfinite(diag_.reference_field_ut) && std::isfinite(diag_.reference_dip_deg));
}

}  // namespace headway
