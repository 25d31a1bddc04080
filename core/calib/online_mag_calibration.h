// Online magnetometer calibration: the hard iron tracked continuously from
// ordinary use, as a phone's own sensor fusion does. The two-axis capture of
// paper section II.A (calib::CalibrateMagnetometer) is the fast start; this
// keeps it right when the hard iron moves (a case, another day: ~20-25 uT
// between Inria recordings) or when there was no capture at all.
//
// Model: after the stored calibration (if any), m = R^T B_enu + b + noise,
// with b the residual hard iron (uT), B_enu constant. Readings that add a new
// direction are kept in a bounded buffer; every refit_interval_s a robust
// Gauss-Newton fit finds (b, |B|, B_up) from
//   |m_i - b| = |B|                       (every reading)
//   (m_i - b) . up_i = B_up               (up_i: device-frame vertical from the AHRS)
//   m_j - b = R_ij^T (m_i - b)            (each reading j and the earliest kept
//                                          reading i at most 2 s before it; R_ij:
//                                          the gyro's rotation between them)
// plus priors: b near the current offset (strong when the start is trusted
// and still consistent, weak otherwise) and, when the site's field is known,
// |B| and B_up near it. The prior decides only what the motion leaves
// unobserved (a phone turned only about the vertical says nothing about b
// along the vertical; the field model or the prior does).
//
// The gyro pairs need no |B|: a turn through a known angle fixes the centre
// of the arc the readings trace, where a sphere fit of a short arc trades
// the centre against the radius (a phone held flat and turned slowly).
//
// A calibration is stale when the readings no longer lie on the sphere
// (|m - b| spread), disagree with the site's field or dip, or the gyro
// pairs alone ask b to move (check_pairs): the prior is then dropped to
// weak and the next fits re-converge from the data.
//
// Soft iron (optional, soft_iron), where the motion observes it: a rarer
// joint fit of a symmetric correction S (trace 3: a scale is |B|'s) with
// b, |B| and B_up, readings S p - b. S is held near its current value by a
// prior, so what walking leaves unobserved (a phone turned only about the
// vertical says little about the vertical axis) stays where it was; the
// gyro pairs observe S as well as b. Accepted only when it lowers the
// readings' radial and pair spread clearly.
#ifndef HEADWAY_CORE_CALIB_ONLINE_MAG_CALIBRATION_H_
#define HEADWAY_CORE_CALIB_ONLINE_MAG_CALIBRATION_H_

#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <vector>

#include <optional>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "core/calib/mag_calibration.h"
#include "core/state_io.h"

namespace headway::calib {

struct OnlineMagSettings {
  bool enabled = true;
  double sample_interval_s = 0.1;  // at most one reading kept per interval, s
  // A kept reading differs from the last kept one by this much, uT (an
  // angle would not do: a hard iron of hundreds of uT hides the rotation).
  double min_change_ut = 4.0;
  int buffer_size = 240;          // kept readings (oldest replaced), count
  int min_samples = 15;           // before the first fit, count
  double refit_interval_s = 2.0;  // s
  // Once settled (trusted, consistent, and the last fit moved the offset
  // less than settled_move_ut or found nothing better), the full fit runs
  // this often; the consistency check still runs every refit_interval_s
  // and a failed one brings the full fit back at once. A fit costs ~70 us
  // (240 readings), most of the per-sample chain at the short interval:
  // 10 s takes the chain from 0.75 to 0.50 us per sample, but costs yaw in
  // disturbed fields (held-out Inria walker: 10.65 -> 12.48 deg mean), so
  // the default keeps every fit (docs/performance.md).
  double settled_refit_interval_s = 2.0;  // s
  double settled_move_ut = 1.0;           // uT
  // Weight of the starting offset, in readings' worth: a trusted start (a
  // capture, a stored calibration) vs none.
  double trusted_prior_samples = 30;
  double weak_prior_samples = 0.05;
  // The site's field (0: unknown) and its dip (positive: field points down).
  double expected_field_ut = 0;
  double expected_dip_deg = 0;
  double field_prior_samples = 20;  // weight of the site's field, readings' worth
  // Accept a fit only with a robust radial spread below this fraction of
  // |B| and |B| in range.
  double max_residual_fraction = 0.08;
  double min_field_ut = 15, max_field_ut = 100;
  // Stale: the current offset's robust radial spread over the buffer above this
  // fraction of |B|, or |B| this far (fraction) from the site's field.
  double stale_fraction = 0.12;
  // With the site's field known, also stale when the readings' median
  // vertical component (m - b) . up departs from the site's by more than
  // 2 stale_fraction of |B|: the dip is wrong. A hard-iron error along the
  // vertical changes |B| little (a flat phone 15 uT off: 42 -> 33 uT, 22 %)
  // but the vertical component a lot (-30 -> -15 uT).
  bool check_dip = true;
  // Also stale when the gyro pairs alone ask the offset to move by more than
  // stale_fraction of |B| (the readings' median radius at the offset), in
  // the directions they determine to max_offset_sigma_ut (the pairs'
  // residual-norm spread as the scale: per axis, ~0.9 uT at the default).
  // A phone held flat with a trusted offset wrong across the vertical (the
  // hard iron of yesterday's recording, 20 uT off) traces a circle that fits
  // a sphere and the site's dip well, so only the rotation between readings
  // shows it; the strong prior on a trusted offset would otherwise let each
  // fit move it by ~2 uT (the robust loss bounds what each reading pulls).
  // A fit the check would call stale at once is not accepted, for at most
  // pair_gate_timeout_s of a stale offset: pairs biased by more than ~12 %
  // of |B| (a gyro bias the AHRS has not learnt yet, a field gradient along
  // the walk, fast turns with the magnetometer's clock skewed) would
  // otherwise freeze the offset, right or wrong, until they agree again.
  // Off without pairs (pair_weight 0).
  bool check_pairs = true;
  double pair_gate_timeout_s = 20;  // s (ten checks)
  double huber_ut = 3.0;            // robust loss threshold on residuals (disturbances), uT
  // Gyro pairs: each kept reading with the earliest one at most
  // pair_max_gap_s before it, when the gyro turned at least
  // pair_min_angle_deg between them, weighted pair_weight per axis (0: off).
  double pair_weight = 1.0;
  double pair_max_gap_s = 2.0;
  double pair_min_angle_deg = 5.0;
  // Accept a fit only when it determines b to this standard deviation along
  // its worst direction, uT (a few disturbed readings over a short arc fit
  // any centre).
  double max_offset_sigma_ut = 2.0;
  // Soft iron (off by default: docs/heading.md has the measurements). Fits
  // run at most every soft_refit_interval_s while the hard iron is trusted
  // and consistent and the readings cover all three axes; S is held within
  // soft_prior_samples readings' worth of its value (per unit of S, times
  // |B|^2). A fit that lowers its own readings' spread goes on probation
  // and is kept only when it also lowers the spread of the next
  // min_samples readings by soft_min_gain (fraction) and soft_min_gain_ut,
  // with S's axes within soft_max_axis_ratio of their mean.
  bool soft_iron = false;
  double soft_refit_interval_s = 20;  // s
  double soft_prior_samples = 10;
  double soft_min_gain = 0.15;
  double soft_min_gain_ut = 0.3;  // uT
  double soft_max_axis_ratio = 1.25;
  // Fit only when S's worst direction is determined to this standard
  // deviation (dimensionless: 0.01 is 1 % of |B|).
  double soft_max_sigma = 0.01;
  // ... and only when the readings' directions cover all three axes (the
  // coverage diagnostic): a phone turned about one axis traces a planar
  // ellipse, which many wrong corrections round off.
  double soft_min_coverage = 0.1;

  bool IsValid(std::string* error) const;
};

// A diagnostic of the calibration's state.
struct OnlineMagQuality {
  Eigen::Vector3d offset_ut = Eigen::Vector3d::Zero();  // b, subtracted from readings
  double field_ut = 0;                                  // fitted |B| (0 before the first fit)
  double vertical_ut = 0;                               // fitted B_up (negative: pointing down)
  double measured_vertical_ut = 0;  // the buffer's median (m - b) . up at the current offset
  double residual_ut = 0;           // radial RMS of the buffer at the current offset
  double coverage = 0;              // smallest/largest eigenvalue of the directions' spread
  int samples = 0;                  // readings in the buffer
  int64_t fits = 0, accepted = 0, stale_detections = 0;
  int64_t checks = 0;          // consistency checks without a fit (settled)
  bool trusted = false;        // offset backed by a capture or a fit
  bool stale = false;          // last check found the offset inconsistent
  double converged_at_s = -1;  // seconds since the first reading at the first accepted fit
  // The online soft-iron correction S (readings S m - offset) and its fits.
  Eigen::Matrix3d soft_iron = Eigen::Matrix3d::Identity();
  int64_t soft_fits = 0, soft_accepted = 0;
};

class OnlineMagCalibrator {
 public:
  explicit OnlineMagCalibrator(const OnlineMagSettings& settings = {});
  // The starting offset (uT, in the stored calibration's output space) and
  // whether it is backed by a capture.
  void Reset(const Eigen::Vector3d& offset_ut, bool trusted);

  // One reading (after the stored calibration, uT) with the device-frame
  // unit vertical (from the AHRS; zero when unknown) at time t_ns.
  void Update(int64_t t_ns, const Eigen::Vector3d& mag_ut, const Eigen::Vector3d& up_device);
  // One gyro sample (rad/s, bias removed where known): integrated for the
  // rotation between kept readings.
  void Propagate(int64_t t_ns, const Eigen::Vector3d& gyro_radps);
  Eigen::Vector3d Apply(const Eigen::Vector3d& mag_ut) const {
    return soft_is_identity_ ? Eigen::Vector3d(mag_ut - q_.offset_ut)
                             : Eigen::Vector3d(q_.soft_iron * mag_ut - q_.offset_ut);
  }

  const OnlineMagQuality& quality() const { return q_; }
  void SaveState(StateWriter* w) const;
  void LoadState(StateReader* r);
  // The gyro's part of the state, written after the rest of a snapshot
  // (snapshots from before it load without: their readings make no pairs).
  void SaveGyroState(StateWriter* w) const;
  void LoadGyroState(StateReader* r);

 private:
  // Kept in floats (0.0001 uT at 1,000 uT: far below the sensor's noise)
  // and unaligned (56 bytes, not 64), since a session holds buffer_size of
  // them.
  struct Reading {
    Eigen::Vector3f mf, upf;  // m after the soft-iron correction; up zero: unknown
    // The gyro's integrated attitude (device -> an arbitrary fixed frame)
    // when kept, and its integration run (-1: none; runs end at gaps).
    Eigen::Quaternion<float, Eigen::DontAlign> gyro_q = Eigen::Quaternionf::Identity();
    int64_t t_ns = 0;
    int64_t gyro_run = -1;
    Eigen::Vector3d m() const { return mf.cast<double>(); }
    Eigen::Vector3d up() const { return upf.cast<double>(); }
    // Written as doubles: the snapshot format from before the floats. A
    // value no float holds loads as NaN, which LoadState refuses (casting
    // it would be undefined).
    template <typename Self, typename Archive>
    static void Serialize(Self& self, Archive& a) {
      Eigen::Vector3d m = self.m(), up = self.up();
      a(m, up);
      if constexpr (!std::is_const_v<Self>) {
        self.mf = ToFloats(m);
        self.upf = ToFloats(up);
      }
    }
    static Eigen::Vector3f ToFloats(const Eigen::Vector3d& v) {
      return v.allFinite() && v.cwiseAbs().maxCoeff() < 1e30
                 ? Eigen::Vector3f(v.cast<float>())
                 : Eigen::Vector3f::Constant(std::numeric_limits<float>::quiet_NaN());
    }
  };
  struct Pair {
    Eigen::Matrix3d m;    // I - R: residual = y - m b
    Eigen::Vector3d y;    // m_j - R m_i
    Eigen::Matrix3d mtm;  // m^T m and m^T y, for the normal equations
    Eigen::Vector3d mty;
    Eigen::Matrix3d rot;  // R
    uint32_t i, j;        // the readings' buffer indices
  };
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a);
  // The fit, from the current offset's consistency (CheckConsistency's
  // spread and radius, just computed).
  void Refit(int64_t t_ns, const std::vector<Pair>& pairs, double cur_rms, double cur_radius);
  // Is the current offset still consistent with the buffer (and the site's
  // field)? Updates residual and stale; returns the robust spread and
  // radius at the current offset.
  void CheckConsistency(const std::vector<Pair>& pairs, double* rms, double* radius);
  // Whether the pairs alone ask offset b to move by more than stale_fraction
  // of radius (check_pairs).
  bool PairsDisagree(const std::vector<Pair>& pairs, const Eigen::Vector3d& b, double radius) const;
  // The dip test at offset b (false when it does not apply), with the
  // buffer's median vertical component in *median_vertical_ut.
  // With `to`, of the buffer's readings mapped by it (a soft-iron candidate).
  bool DipWrong(const Eigen::Vector3d& b, double* median_vertical_ut,
                const Eigen::Matrix3d* to = nullptr) const;
  // Robust spread (1.4826 MAD) of the buffer's distances from centre b,
  // and their median in *radius (disturbed readings must not decide).
  double RadialSpread(const Eigen::Vector3d& b, double* radius) const;
  // The soft-iron fit (see soft_iron above).
  void FitSoftIron();
  // A fitted S on probation: kept when it also lowers the spread of the
  // readings kept after its fit, by soft_min_gain.
  void TrySoftIron();
  struct PendingSoftIron {
    Eigen::Matrix3d s;
    Eigen::Vector3d b;
    double up;
    int64_t fitted_to_ns;
    Eigen::Vector3d offset_at_fit_ut;  // the hard iron when it was fitted
  };
  std::optional<PendingSoftIron> pending_soft_;
  // The buffer's gyro pairs (see the model above).
  void Pairs(std::vector<Pair>* out) const;
  // Robust spread (1.4826 MAD about 0) of the pairs' residual norms at b;
  // 0 without pairs.
  static double PairSpread(const std::vector<Pair>& pairs, const Eigen::Vector3d& b);

  OnlineMagSettings s_;
  OnlineMagQuality q_;
  std::vector<Reading> buffer_;
  size_t next_ = 0;  // ring position once full
  Eigen::Vector3d last_kept_ = Eigen::Vector3d::Zero();
  int64_t last_kept_ns_ = INT64_MIN, last_fit_ns_ = INT64_MIN, first_ns_ = INT64_MIN;
  // The gyro integrated since the run began; not kept at unit norm (see
  // Propagate).
  Eigen::Quaterniond gyro_q_ = Eigen::Quaterniond::Identity();
  int64_t gyro_t_ns_ = INT64_MIN, gyro_run_ = 0;
  // The settled cadence: when the last full fit ran and whether it left
  // the offset settled (snapshot tail: SaveCadenceState).
  int64_t last_full_fit_ns_ = INT64_MIN;
  bool settled_ = false;
  int64_t last_soft_ns_ = INT64_MIN;
  bool soft_is_identity_ = true;  // q_.soft_iron is I (Apply skips the product)
  // When the offset was first found stale since the last accepted fit
  // (INT64_MIN: it is not); the pair gate yields pair_gate_timeout_s after.
  int64_t stale_since_ns_ = INT64_MIN;

 public:
  // The cadence's part of the state, written after the gyro's (older
  // snapshots load without it and fit at the short interval until settled).
  void SaveCadenceState(StateWriter* w) const { (*w)(last_full_fit_ns_, settled_, q_.checks); }
  void LoadCadenceState(StateReader* r) {
    (*r)(last_full_fit_ns_, settled_, q_.checks);
    r->Require(q_.checks >= 0);
    // A full fit stamped after the last check is damage: fit at the next one.
    if (last_full_fit_ns_ != INT64_MIN && last_full_fit_ns_ > last_fit_ns_) {
      last_full_fit_ns_ = INT64_MIN;
      settled_ = false;
    }
  }
  // The soft iron's part, written after the cadence's (older snapshots load
  // without it: S = I).
  void SaveSoftIronState(StateWriter* w) const;
  void LoadSoftIronState(StateReader* r);
  // The pair gate's clock, written last (older snapshots: not stale since).
  void SavePairGateState(StateWriter* w) const { (*w)(stale_since_ns_); }
  void LoadPairGateState(StateReader* r) {
    (*r)(stale_since_ns_);
    r->Require(stale_since_ns_ == INT64_MIN ||
               (last_fit_ns_ != INT64_MIN && stale_since_ns_ <= last_fit_ns_));
  }
};

// What the AHRS is given: the stored calibration (a capture, the user's
// last session), then the online offset.
class MagCalibrationChain {
 public:
  MagCalibrationChain(std::optional<MagCalibration> stored, const OnlineMagSettings& settings);
  // The calibrated reading (before any capture or accepted fit: the reading
  // as given, which may already be calibrated by the phone). `up` is the
  // device-frame vertical (zero: unknown). *recalibrated_ut is how far the
  // offset has moved since it was last reported (0 while under 2 uT).
  Eigen::Vector3d Apply(int64_t t_ns, const Eigen::Vector3d& raw_ut, const Eigen::Vector3d& up,
                        double* recalibrated_ut);
  void AddGyro(int64_t t_ns, const Eigen::Vector3d& gyro_radps) {
    if (enabled_) online_.Propagate(t_ns, gyro_radps);
  }
  // The stored calibration with the online offset folded in (what to keep
  // for the user's next session); nullopt when there is neither.
  std::optional<MagCalibration> Current() const;
  const OnlineMagCalibrator& online() const { return online_; }
  bool enabled() const { return enabled_; }
  // Whether the readings Apply gave so far were calibrated: a stored
  // calibration, or an online offset already reported.
  bool calibrated() const { return stored_.has_value() || !reported_ut_.isZero(); }
  void SaveState(StateWriter* w) const { (*w)(online_, reported_ut_); }
  void LoadState(StateReader* r) { (*r)(online_, reported_ut_); }
  void SaveGyroState(StateWriter* w) const { online_.SaveGyroState(w); }
  void LoadGyroState(StateReader* r) { online_.LoadGyroState(r); }
  void SaveCadenceState(StateWriter* w) const { online_.SaveCadenceState(w); }
  void LoadCadenceState(StateReader* r) { online_.LoadCadenceState(r); }
  void SaveSoftIronState(StateWriter* w) const { online_.SaveSoftIronState(w); }
  void LoadSoftIronState(StateReader* r) { online_.LoadSoftIronState(r); }
  void SavePairGateState(StateWriter* w) const { online_.SavePairGateState(w); }
  void LoadPairGateState(StateReader* r) { online_.LoadPairGateState(r); }

 private:
  std::optional<MagCalibration> stored_;
  bool enabled_;
  OnlineMagCalibrator online_;
  Eigen::Vector3d reported_ut_ = Eigen::Vector3d::Zero();  // the offset last reported
};

}  // namespace headway::calib

#endif  // HEADWAY_CORE_CALIB_ONLINE_MAG_CALIBRATION_H_
