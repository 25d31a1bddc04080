// Magnetometer calibration by ellipsoid fitting (paper section II.A, eqs.
// 1-4): finds the soft-iron matrix A^-1 (symmetric) and hard-iron offset b
// such that |A^-1 (m_raw - b)| = B for raw readings m_raw taken while the
// phone rotates in one place. The paper's simplified protocol, a rotation
// about two perpendicular device axes (2-4 s), suffices: two circles in
// perpendicular planes determine the ellipsoid.
#ifndef HEADWAY_CORE_CALIB_MAG_CALIBRATION_H_
#define HEADWAY_CORE_CALIB_MAG_CALIBRATION_H_

#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "core/types.h"

namespace headway::calib {

struct MagCalibration {
  Eigen::Matrix3d soft_iron_inv = Eigen::Matrix3d::Identity();  // A^-1 (times the online S)
  Eigen::Vector3d hard_iron_ut = Eigen::Vector3d::Zero();       // b, uT
  double field_ut = 0;  // B: the local field magnitude the fit normalises to

  Eigen::Vector3d Apply(const Eigen::Vector3d& raw_ut) const {
    return soft_iron_inv * (raw_ut - hard_iron_ut);
  }
  template <typename Self, typename Archive>
  static void Serialize(Self& c, Archive& a) {
    a(c.soft_iron_inv, c.hard_iron_ut, c.field_ut);
  }
};

enum class EllipsoidModel {
  kAuto,      // full, falling back to diagonal, then sphere, when ill-posed
  kFull,      // symmetric soft iron (9 parameters + scale)
  kDiagonal,  // axis-aligned soft iron (6 parameters)
  kSphere,    // hard iron only (4 parameters)
};

struct MagCalibrationOptions {
  EllipsoidModel model = EllipsoidModel::kAuto;
  int min_samples = 50;
  // Coverage: smallest / largest eigenvalue of the covariance of the
  // readings (1 for a full sphere, ~0 for a spin about one axis).
  double min_coverage_ratio = 0.05;  // dimensionless
  // Outlier rejection: residuals beyond this many robust sigmas are dropped
  // and the fit is repeated (up to outlier_rounds times).
  double outlier_sigmas = 4.0;
  int outlier_rounds = 2;
  // Reference field magnitude; 0 = the fitted ellipsoid's mean radius.
  double reference_field_ut = 0;
  // A field outside this range means the data is not a magnetometer in uT.
  double min_field_ut = 5, max_field_ut = 200;

  bool IsValid(std::string* error) const;
};

struct MagCalibrationReport {
  MagCalibration calibration;
  EllipsoidModel model_used = EllipsoidModel::kFull;
  int samples_used = 0, outliers_rejected = 0;
  double coverage_ratios[3] = {0, 0, 0};  // covariance eigenvalues / largest, ascending
  // Spread of |B|: of the raw readings, and after calibration.
  double raw_magnitude_std_ut = 0, calibrated_magnitude_std_ut = 0;
  double residual_rms_ut = 0;  // RMS of |A^-1(m - b)| - B
  // Variance reduction of |B| normalised by its mean (so rescaling does not
  // count): 100 * (1 - cv_after^2 / cv_before^2), cv = std/mean of |m| with
  // m the raw reading. The paper reports 94.08 % for its two-axis method.
  double variance_reduction_pct = 0;
  std::string summary;  // one line for people
};

// Fits a calibration to raw readings (uT). Errors say what is wrong: too few
// samples, which motion is missing (coverage), or a degenerate fit.
absl::StatusOr<MagCalibrationReport> CalibrateMagnetometer(
    const std::vector<Eigen::Vector3d>& raw_ut, const MagCalibrationOptions& options = {});

// Heading steadiness while the phone is still (a quality figure of the
// calibration): over windows of window_s in which |a| varies by less than
// max_accel_std_mps2 and |w| stays below max_gyro_radps, the circular
// standard deviation of the tilt-compensated heading of device +y, from the
// raw and from the calibrated magnetometer, averaged over the windows.
struct StaticHeadingSpread {
  int windows = 0;
  double raw_std_deg = 0, calibrated_std_deg = 0;
};
StaticHeadingSpread MeasureStaticHeadingSpread(const std::vector<ImuSample>& merged,
                                               const MagCalibration& calibration,
                                               double window_s = 1.0,
                                               double max_accel_std_mps2 = 0.05,
                                               double max_gyro_radps = 0.05);

}  // namespace headway::calib

#endif  // HEADWAY_CORE_CALIB_MAG_CALIBRATION_H_
