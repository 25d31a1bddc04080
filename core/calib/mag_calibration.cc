#include "core/calib/mag_calibration.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Dense"
#include "Eigen/Eigenvalues"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace headway::calib {
namespace {

using Eigen::Matrix3d;
using Eigen::MatrixXd;
using Eigen::Vector3d;
using Eigen::VectorXd;

constexpr double kPi = 3.14159265358979323846;
// When the second smallest singular value of the design matrix is within this
// factor of the smallest, the full fit is treated as under-determined.
constexpr double kNullRatio = 5.0;

const char* ModeName(EllipsoidModel m) {
  switch (m) {
    case EllipsoidModel::kFull:
      return "full";
    case EllipsoidModel::kDiagonal:
      return "diagonal";
    case EllipsoidModel::kSphere:
      return "sphere";
    case EllipsoidModel::kAuto:
      break;
  }
  return "auto";
}

// Li & Griffiths' ellipsoid-specific least squares ("Least squares ellipsoid
// specific fitting", 2004): minimise |D v|^2 subject to 4J - I^2 = 1 (with
// k = 4), which forces an ellipsoid, via a 6x6 generalised eigenproblem. The
// design matrix columns are x^2 y^2 z^2 2yz 2xz 2xy 2x 2y 2z 1. Returns false
// when no positive eigenvalue exists (degenerate data).
bool ConstrainedEllipsoid(const MatrixXd& d, Matrix3d* m, Vector3d* n, double* k) {
  const MatrixXd s = d.transpose() * d;
  const MatrixXd s11 = s.topLeftCorner(6, 6), s12 = s.topRightCorner(6, 4),
                 s22 = s.bottomRightCorner(4, 4);
  Eigen::Matrix<double, 6, 6> c = Eigen::Matrix<double, 6, 6>::Zero();
  const double kk = 4;
  c.topLeftCorner(3, 3).setConstant(kk / 2 - 1);
  c.topLeftCorner(3, 3).diagonal().setConstant(-1);
  c.bottomRightCorner(3, 3).diagonal().setConstant(-kk);
  const Eigen::FullPivLU<MatrixXd> s22_lu(s22);
  if (!s22_lu.isInvertible()) return false;
  const MatrixXd reduced = s11 - s12 * s22_lu.solve(s12.transpose());
  Eigen::EigenSolver<MatrixXd> es(c.inverse() * reduced);
  int best = -1;
  for (int i = 0; i < 6; ++i) {
    if (std::abs(es.eigenvalues()(i).imag()) > 1e-9) continue;
    if (es.eigenvalues()(i).real() > 0 &&
        (best < 0 || es.eigenvalues()(i).real() > es.eigenvalues()(best).real())) {
      best = i;
    }
  }
  if (best < 0) return false;
  const VectorXd v1 = es.eigenvectors().col(best).real();
  const VectorXd v2 = -s22_lu.solve(s12.transpose() * v1);
  *m << v1(0), v1(5), v1(4), v1(5), v1(1), v1(3), v1(4), v1(3), v1(2);
  *n << v2(0), v2(1), v2(2);
  *k = v2(3);
  return true;
}

// Fit of x^T M x + 2 n^T x + d = 0 on data centred and scaled for
// conditioning: ellipsoid-specific least squares for the full model when the
// data determine it, otherwise (and for the restricted models) the smallest
// singular vector of the design matrix. Returns false when the quadric is
// not an ellipsoid.
bool FitQuadric(const std::vector<Vector3d>& p, EllipsoidModel model, MagCalibration* out) {
  Vector3d mean = Vector3d::Zero();
  for (const Vector3d& v : p) mean += v;
  mean /= p.size();
  double scale = 0;
  for (const Vector3d& v : p) scale += (v - mean).norm();
  scale /= p.size();
  if (!(scale > 0)) return false;

  const int cols = model == EllipsoidModel::kFull ? 10 : model == EllipsoidModel::kDiagonal ? 7 : 5;
  MatrixXd d(p.size(), cols);
  for (size_t i = 0; i < p.size(); ++i) {
    const Vector3d v = (p[i] - mean) / scale;
    const double x = v.x(), y = v.y(), z = v.z();
    if (model == EllipsoidModel::kFull) {
      d.row(i) << x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z, 1;
    } else if (model == EllipsoidModel::kDiagonal) {
      d.row(i) << x * x, y * y, z * z, 2 * x, 2 * y, 2 * z, 1;
    } else {
      d.row(i) << x * x + y * y + z * z, 2 * x, 2 * y, 2 * z, 1;
    }
  }
  Eigen::JacobiSVD<MatrixXd> svd(d, Eigen::ComputeThinV);
  VectorXd c = svd.matrixV().col(cols - 1);
  const VectorXd sv = svd.singularValues();
  const bool underdetermined =
      model == EllipsoidModel::kFull && sv(cols - 2) < kNullRatio * sv(cols - 1);
  if (underdetermined) {
    // Rotation about two axes leaves one direction undetermined: the data's
    // two circles share their intersection points, so 8 constraints meet 9
    // unknowns. Within the near-null plane pick the quadric with the least
    // cross-axis coupling.
    const VectorXd v1 = c, v2 = svd.matrixV().col(cols - 2);
    double best = 1e300;
    for (int k = 0; k < 720; ++k) {
      const double t = kPi * k / 720;
      const VectorXd ct = std::cos(t) * v1 + std::sin(t) * v2;
      Matrix3d mt;
      mt << ct(0), ct(3), ct(4), ct(3), ct(1), ct(5), ct(4), ct(5), ct(2);
      const double tr = mt.trace();
      if (std::abs(tr) < 1e-12) continue;
      // Smallest off-diagonal (cross-axis) soft iron: the axis-aligned part is
      // well determined by the two circles, the cross terms are not.
      Matrix3d off = mt;
      off.diagonal().setZero();
      const double cost = off.squaredNorm() / (tr * tr);
      if (cost < best) {
        best = cost;
        c = ct;
      }
    }
  }
  Matrix3d m = Matrix3d::Zero();
  Vector3d n;
  double k;
  if (model == EllipsoidModel::kFull && !underdetermined) {
    MatrixXd dl(p.size(), 10);  // Li & Griffiths' column order
    for (size_t i = 0; i < p.size(); ++i) {
      const Vector3d v = (p[i] - mean) / scale;
      const double x = v.x(), y = v.y(), z = v.z();
      dl.row(i) << x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z, 1;
    }
    if (!ConstrainedEllipsoid(dl, &m, &n, &k)) return false;
  } else if (model == EllipsoidModel::kFull) {
    m << c(0), c(3), c(4), c(3), c(1), c(5), c(4), c(5), c(2);
    n << c(6), c(7), c(8);
    k = c(9);
  } else if (model == EllipsoidModel::kDiagonal) {
    m.diagonal() << c(0), c(1), c(2);
    n << c(3), c(4), c(5);
    k = c(6);
  } else {
    m.diagonal().setConstant(c(0));
    n << c(1), c(2), c(3);
    k = c(4);
  }
  if (m.trace() < 0) {  // the sign of the null vector is arbitrary
    m = -m;
    n = -n;
    k = -k;
  }
  Eigen::SelfAdjointEigenSolver<Matrix3d> eig(m);
  if (eig.eigenvalues().minCoeff() <= 1e-9 * eig.eigenvalues().maxCoeff()) return false;
  const Vector3d centre = -m.ldlt().solve(n);
  const double r = centre.dot(m * centre) - k;  // (x-c)^T M (x-c) = r
  if (!(r > 0)) return false;
  const Matrix3d m_unit = m / r;  // (x-c)^T M_unit (x-c) = 1
  Eigen::SelfAdjointEigenSolver<Matrix3d> eu(m_unit);
  const Matrix3d sqrt_m =
      eu.eigenvectors() * eu.eigenvalues().cwiseSqrt().asDiagonal() * eu.eigenvectors().transpose();
  // Back to uT: x = mean + scale * v; |sqrt_m (v - c)| = 1.
  out->hard_iron_ut = mean + scale * centre;
  out->soft_iron_inv = sqrt_m / scale;  // maps raw - b to the unit sphere
  return true;
}

}  // namespace

bool MagCalibrationOptions::IsValid(std::string* error) const {
  if (min_samples < 10) {
    *error = "min_samples must be >= 10";
  } else if (!(min_coverage_ratio >= 0 && min_coverage_ratio < 1)) {
    *error = "min_coverage_ratio must be in [0, 1)";
  } else if (!(outlier_sigmas > 1)) {
    *error = "outlier_sigmas must be > 1";
  } else if (outlier_rounds < 0 || outlier_rounds > 10) {
    *error = "outlier_rounds must be in [0, 10]";
  } else if (reference_field_ut < 0) {
    *error = "reference_field_ut must be >= 0";
  } else if (!(min_field_ut > 0 && max_field_ut > min_field_ut)) {
    *error = "need 0 < min_field_ut < max_field_ut";
  } else {
    return true;
  }
  return false;
}

absl::StatusOr<MagCalibrationReport> CalibrateMagnetometer(const std::vector<Vector3d>& raw,
                                                           const MagCalibrationOptions& o) {
  std::string error;
  if (!o.IsValid(&error)) return absl::InvalidArgumentError(error);
  for (const Vector3d& v : raw) {
    if (!v.allFinite())
      return absl::InvalidArgumentError("magnetometer readings contain NaN or Inf");
  }
  if (static_cast<int>(raw.size()) < o.min_samples) {
    return absl::InvalidArgumentError(
        absl::StrCat("need at least ", o.min_samples, " magnetometer readings, got ", raw.size(),
                     "; record 2-4 s while rotating the phone about two perpendicular axes"));
  }

  MagCalibrationReport report;
  // Coverage: a rotation about one axis keeps the readings in a plane
  // normal to that axis, so the spread of the readings (covariance
  // eigenvalues, relative to the largest) must be three-dimensional.
  Vector3d mean = Vector3d::Zero();
  for (const Vector3d& v : raw) mean += v;
  mean /= raw.size();
  Matrix3d cov = Matrix3d::Zero();
  for (const Vector3d& v : raw) cov += (v - mean) * (v - mean).transpose();
  cov /= raw.size();
  Eigen::SelfAdjointEigenSolver<Matrix3d> se(cov);
  const double largest = std::max(se.eigenvalues()(2), 1e-12);
  for (int i = 0; i < 3; ++i) report.coverage_ratios[i] = se.eigenvalues()(i) / largest;
  if (se.eigenvalues()(2) < 1.0) {
    return absl::FailedPreconditionError(
        "the magnetometer readings barely change: rotate the phone about two perpendicular axes");
  }
  if (report.coverage_ratios[0] < o.min_coverage_ratio) {
    const Vector3d axis_dir = se.eigenvectors().col(0).cwiseAbs();
    int axis;
    axis_dir.maxCoeff(&axis);
    const char* names[] = {"x", "y", "z"};
    return absl::FailedPreconditionError(absl::StrFormat(
        "insufficient rotation coverage (spread ratios %.3f %.3f %.3f, need >= %.3f): this looks "
        "like a rotation about the device %s axis only: also rotate about a perpendicular axis",
        report.coverage_ratios[0], report.coverage_ratios[1], report.coverage_ratios[2],
        o.min_coverage_ratio, names[axis]));
  }

  // Gross outliers first, against a sphere (robust enough for spikes of tens
  // of uT; soft iron distorts the radius by a few percent only).
  std::vector<Vector3d> pts = raw;
  for (int round = 0; round < 3; ++round) {
    MagCalibration sp;
    if (!FitQuadric(pts, EllipsoidModel::kSphere, &sp)) break;
    std::vector<double> r;
    for (const Vector3d& v : pts) r.push_back((v - sp.hard_iron_ut).norm());
    std::vector<double> sorted = r;
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    const double med = sorted[sorted.size() / 2];
    std::vector<Vector3d> kept;
    for (size_t i = 0; i < pts.size(); ++i) {
      if (std::abs(r[i] - med) <= 0.25 * med) kept.push_back(pts[i]);
    }
    if (kept.size() == pts.size() || static_cast<int>(kept.size()) < o.min_samples) break;
    report.outliers_rejected += static_cast<int>(pts.size() - kept.size());
    pts = std::move(kept);
  }
  const EllipsoidModel order[] = {EllipsoidModel::kFull, EllipsoidModel::kDiagonal,
                                  EllipsoidModel::kSphere};
  MagCalibration cal;
  EllipsoidModel used = EllipsoidModel::kAuto;
  for (int round = 0; round <= o.outlier_rounds; ++round) {
    bool ok = false;
    for (EllipsoidModel m : order) {
      if (o.model != EllipsoidModel::kAuto && m != o.model) continue;
      if (FitQuadric(pts, m, &cal)) {
        used = m;
        ok = true;
        break;
      }
    }
    if (!ok) {
      return absl::FailedPreconditionError(absl::StrCat(
          "degenerate ellipsoid fit (model ", ModeName(o.model),
          "): the readings do not lie on an ellipsoid; check for a moving magnet nearby"));
    }
    // Robust outlier rejection on the normalised radius.
    std::vector<double> res;
    res.reserve(pts.size());
    for (const Vector3d& v : pts) res.push_back(cal.Apply(v).norm() - 1.0);
    std::vector<double> abs_res(res.size());
    std::transform(res.begin(), res.end(), abs_res.begin(), [](double r) { return std::abs(r); });
    std::nth_element(abs_res.begin(), abs_res.begin() + abs_res.size() / 2, abs_res.end());
    const double sigma = 1.4826 * abs_res[abs_res.size() / 2] + 1e-12;
    std::vector<Vector3d> kept;
    for (size_t i = 0; i < pts.size(); ++i) {
      if (std::abs(res[i]) <= o.outlier_sigmas * sigma) kept.push_back(pts[i]);
    }
    if (kept.size() == pts.size() || round == o.outlier_rounds) break;
    report.outliers_rejected += static_cast<int>(pts.size() - kept.size());
    pts = std::move(kept);
    if (static_cast<int>(pts.size()) < o.min_samples) {
      return absl::FailedPreconditionError(
          "too many outliers: fewer than min_samples readings left");
    }
  }

  // Scale to the reference field: by default the geometric mean radius of
  // the raw ellipsoid, so A^-1 keeps the readings' own magnitude.
  const double geo_radius = std::cbrt(1.0 / std::abs(cal.soft_iron_inv.determinant()));
  const double field = o.reference_field_ut > 0 ? o.reference_field_ut : geo_radius;
  if (field < o.min_field_ut || field > o.max_field_ut) {
    return absl::FailedPreconditionError(absl::StrFormat(
        "fitted field magnitude %.1f uT is outside [%g, %g] uT: not magnetometer data in uT?",
        field, o.min_field_ut, o.max_field_ut));
  }
  cal.soft_iron_inv *= field;
  cal.field_ut = field;

  // Quality on all readings (outliers included: that is what users see).
  double sr = 0, sr2 = 0, sc = 0, sc2 = 0, res2 = 0;
  for (const Vector3d& v : raw) {
    const double r = v.norm(), c = cal.Apply(v).norm();
    sr += r;
    sr2 += r * r;
    sc += c;
    sc2 += c * c;
    res2 += (c - field) * (c - field);
  }
  const double n = static_cast<double>(raw.size());
  const double mr = sr / n, mc = sc / n;
  const double vr = std::max(0.0, sr2 / n - mr * mr), vc = std::max(0.0, sc2 / n - mc * mc);
  report.raw_magnitude_std_ut = std::sqrt(vr);
  report.calibrated_magnitude_std_ut = std::sqrt(vc);
  report.residual_rms_ut = std::sqrt(res2 / n);
  const double cv_raw2 = vr / (mr * mr), cv_cal2 = vc / (mc * mc);
  report.variance_reduction_pct = cv_raw2 > 0 ? 100.0 * (1.0 - cv_cal2 / cv_raw2) : 0.0;
  report.calibration = cal;
  report.model_used = used;
  report.samples_used = static_cast<int>(pts.size());
  report.summary = absl::StrFormat(
      "%s ellipsoid from %d readings (%d outliers): hard iron (%.1f, %.1f, %.1f) uT, field %.1f "
      "uT, "
      "|B| std %.2f -> %.2f uT, variance reduction %.2f %%",
      ModeName(used), report.samples_used, report.outliers_rejected, cal.hard_iron_ut.x(),
      cal.hard_iron_ut.y(), cal.hard_iron_ut.z(), field, report.raw_magnitude_std_ut,
      report.calibrated_magnitude_std_ut, report.variance_reduction_pct);
  return report;
}

namespace {
// Heading of device +y from the field m and the vertical up (device frame).
double TiltCompensatedHeading(const Vector3d& m, const Vector3d& up) {
  const Vector3d north = (m - m.dot(up) * up).normalized();
  const Vector3d east = north.cross(up);
  return std::atan2(east.y(), north.y());
}

double CircularStdDeg(const std::vector<double>& a) {
  double s = 0, c = 0;
  for (double x : a) {
    s += std::sin(x);
    c += std::cos(x);
  }
  const double r = std::min(1.0, std::hypot(s, c) / a.size());
  return std::sqrt(-2 * std::log(std::max(r, 1e-12))) * 180 / kPi;
}
}  // namespace

StaticHeadingSpread MeasureStaticHeadingSpread(const std::vector<ImuSample>& merged,
                                               const MagCalibration& calibration, double window_s,
                                               double max_accel_std_mps2, double max_gyro_radps) {
  StaticHeadingSpread out;
  double raw_sum = 0, cal_sum = 0;
  size_t i = 0;
  while (i < merged.size()) {
    size_t j = i;
    while (j < merged.size() && NsToS(merged[j].t_ns - merged[i].t_ns) < window_s) ++j;
    if (j == merged.size()) break;
    // Still? |a| steady, gyro small, every sample has accel and mag.
    double an = 0, an2 = 0;
    bool ok = j - i >= 10;
    Vector3d up = Vector3d::Zero();
    for (size_t k = i; ok && k < j; ++k) {
      const ImuSample& s = merged[k];
      ok = s.has_accel && s.has_mag && (!s.has_gyro || s.gyro_radps.norm() < max_gyro_radps);
      an += s.accel_mps2.norm();
      an2 += s.accel_mps2.squaredNorm();
      up += s.accel_mps2;
    }
    const double n = static_cast<double>(j - i);
    if (ok && std::sqrt(std::max(0.0, an2 / n - (an / n) * (an / n))) < max_accel_std_mps2) {
      up.normalize();
      std::vector<double> raw, cal;
      for (size_t k = i; k < j; ++k) {
        raw.push_back(TiltCompensatedHeading(merged[k].mag_ut, up));
        cal.push_back(TiltCompensatedHeading(calibration.Apply(merged[k].mag_ut), up));
      }
      raw_sum += CircularStdDeg(raw);
      cal_sum += CircularStdDeg(cal);
      ++out.windows;
    }
    i = j;
  }
  if (out.windows > 0) {
    out.raw_std_deg = raw_sum / out.windows;
    out.calibrated_std_deg = cal_sum / out.windows;
  }
  return out;
}

}  // namespace headway::calib
