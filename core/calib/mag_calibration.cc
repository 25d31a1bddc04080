#include "core/calib/mag_calibration.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Dense"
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

// Algebraic fit of x^T M x + 2 n^T x + d = 0 by the smallest singular vector
// of the design matrix, on data centred and scaled for conditioning. Returns
// false when the quadric is not an ellipsoid.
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
  if (model == EllipsoidModel::kFull && sv(cols - 2) < kNullRatio * sv(cols - 1)) {
    // Rotation about two axes leaves one direction undetermined: the data's
    // two circles share their intersection points, so 8 constraints meet 9
    // unknowns. Within the near-null plane pick the most spherical quadric
    // with the least cross-axis coupling.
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
  if (model == EllipsoidModel::kFull) {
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

}  // namespace headway::calib
