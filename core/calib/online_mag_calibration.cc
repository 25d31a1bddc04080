#include "core/calib/online_mag_calibration.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "Eigen/Cholesky"
#include "Eigen/Eigenvalues"
#include "core/geometry.h"
#include "core/rank_select.h"
#include "core/types.h"

namespace headway::calib {

bool OnlineMagSettings::IsValid(std::string* error) const {
  auto fail = [error](const char* what) {
    *error = what;
    return false;
  };
  if (!(sample_interval_s > 0 && sample_interval_s <= 10)) {
    return fail("sample_interval_s: must be in (0, 10]");
  }
  if (!(min_change_ut >= 0 && min_change_ut < 1000))
    return fail("min_change_ut: must be in [0, 1000)");
  if (buffer_size < 10 || buffer_size > 100000) return fail("buffer_size: must be in [10, 100000]");
  if (min_samples < 5 || min_samples > buffer_size) {
    return fail("min_samples: must be in [5, buffer_size]");
  }
  if (!(refit_interval_s > 0)) return fail("refit_interval_s: must be > 0");
  if (!(settled_refit_interval_s >= refit_interval_s && settled_refit_interval_s <= 3600))
    return fail("settled_refit_interval_s: must be in [refit_interval_s, 3600]");
  if (!(settled_move_ut >= 0 && settled_move_ut < 1000))
    return fail("settled_move_ut: must be in [0, 1000)");
  if (!(trusted_prior_samples >= 0 && weak_prior_samples >= 0 && field_prior_samples >= 0)) {
    return fail("prior weights: must be >= 0");
  }
  if (!(expected_field_ut >= 0 && expected_field_ut < 1000)) {
    return fail("expected_field_ut: must be in [0, 1000)");
  }
  if (!(std::abs(expected_dip_deg) <= 90)) return fail("expected_dip_deg: must be in [-90, 90]");
  if (!(max_residual_fraction > 0 && stale_fraction > 0 && huber_ut > 0)) {
    return fail("max_residual_fraction, stale_fraction, huber_ut: must be > 0");
  }
  if (!(min_field_ut > 0 && max_field_ut > min_field_ut)) {
    return fail("need 0 < min_field_ut < max_field_ut");
  }
  if (!(pair_weight >= 0 && pair_weight <= 100)) return fail("pair_weight: must be in [0, 100]");
  if (!(pair_max_gap_s > 0 && pair_max_gap_s <= 60))
    return fail("pair_max_gap_s: must be in (0, 60]");
  if (!(pair_gate_timeout_s >= 0)) return fail("pair_gate_timeout_s: must be >= 0");
  if (!(pair_min_angle_deg >= 0 && pair_min_angle_deg < 180))
    return fail("pair_min_angle_deg: must be in [0, 180)");
  if (!(max_offset_sigma_ut > 0 && max_offset_sigma_ut <= 1e6))
    return fail("max_offset_sigma_ut: must be in (0, 1e6]");
  if (!(soft_refit_interval_s >= refit_interval_s && soft_refit_interval_s <= 3600))
    return fail("soft_refit_interval_s: must be in [refit_interval_s, 3600]");
  if (!(soft_prior_samples >= 0 && soft_prior_samples <= 1e6))
    return fail("soft_prior_samples: must be in [0, 1e6]");
  if (!(soft_min_gain >= 0 && soft_min_gain < 1)) return fail("soft_min_gain: must be in [0, 1)");
  if (!(soft_min_gain_ut >= 0 && soft_min_gain_ut < 100))
    return fail("soft_min_gain_ut: must be in [0, 100)");
  if (!(soft_max_axis_ratio > 1 && soft_max_axis_ratio <= 2))
    return fail("soft_max_axis_ratio: must be in (1, 2]");
  if (!(soft_max_sigma > 0 && soft_max_sigma <= 1))
    return fail("soft_max_sigma: must be in (0, 1]");
  if (!(soft_min_coverage >= 0 && soft_min_coverage <= 1))
    return fail("soft_min_coverage: must be in [0, 1]");
  if (soft_iron && 2 * min_samples > buffer_size)
    return fail(
        "soft_iron needs buffer_size >= 2 min_samples (a fit, then readings to test it on)");
  return true;
}

OnlineMagCalibrator::OnlineMagCalibrator(const OnlineMagSettings& settings) : s_(settings) {
  buffer_.reserve(static_cast<size_t>(s_.buffer_size));
}

void OnlineMagCalibrator::Reset(const Eigen::Vector3d& offset_ut, bool trusted) {
  q_ = OnlineMagQuality{};
  q_.offset_ut = offset_ut;
  q_.trusted = trusted;
  buffer_.clear();
  next_ = 0;
  last_kept_ns_ = last_fit_ns_ = first_ns_ = last_full_fit_ns_ = last_soft_ns_ = INT64_MIN;
  stale_since_ns_ = INT64_MIN;
  settled_ = false;
  soft_is_identity_ = true;
  pending_soft_.reset();
  gyro_t_ns_ = INT64_MIN;
  ++gyro_run_;
}

namespace {
// Longer gyro gaps end an integration run: the rotation across is unknown.
constexpr int64_t kMaxGyroGapNs = 200'000'000;

// The median (upper, of an even count); reorders *v.
double Median(std::vector<double>* v) {
  const int n = static_cast<int>(v->size());
  return SelectRank(v->data(), n, n / 2);
}
// Robust spread, 1.4826 MAD, of *v about its median (in *median when
// given): disturbed readings must not decide. Reorders *v.
double RobustSpread(std::vector<double>* v, double* median = nullptr) {
  const double med = Median(v);
  for (double& x : *v) x = std::abs(x - med);
  if (median) *median = med;
  return 1.4826 * Median(v);
}
// Scratch for the medians of a fit (each thread's own: a session's fits run
// on one thread at a time, and sessions need not each hold one).
std::vector<double>& Scratch(size_t n) {
  thread_local std::vector<double> v;
  v.resize(n);
  return v;
}
// A fit's view of the buffer: the readings as doubles, one array per
// coordinate, and one Gauss-Newton pass's differences and norms, so that
// the square roots run two at a time (they were most of a fit's time).
// Each thread's own, as Scratch.
struct FitPoints {
  Eigen::ArrayXd mx, my, mz, ux, uy, uz, dx, dy, dz, norm, pair_norm;
  std::vector<char> has_up;  // the reading's vertical is known
};
// m b, inlined (Eigen's call was not). The sums are in the order Eigen's
// SSE2 product takes (two rows by columns, the last split), which kept
// this change's fits bit for bit on x86-64 without FMA.
inline Eigen::Vector3d Times(const Eigen::Matrix3d& m, const Eigen::Vector3d& b) {
  return {m(0, 0) * b.x() + m(0, 1) * b.y() + m(0, 2) * b.z(),
          m(1, 0) * b.x() + m(1, 1) * b.y() + m(1, 2) * b.z(),
          m(2, 0) * b.x() + (m(2, 1) * b.y() + m(2, 2) * b.z())};
}
template <typename Readings>
FitPoints& Points(const Readings& buffer) {
  thread_local FitPoints p;
  const auto n = static_cast<Eigen::Index>(buffer.size());
  for (Eigen::ArrayXd* a : {&p.mx, &p.my, &p.mz, &p.ux, &p.uy, &p.uz}) a->resize(n);
  p.has_up.resize(buffer.size());
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto& r = buffer[static_cast<size_t>(i)];
    p.mx[i] = r.mf.x(), p.my[i] = r.mf.y(), p.mz[i] = r.mf.z();
    p.ux[i] = r.upf.x(), p.uy[i] = r.upf.y(), p.uz[i] = r.upf.z();
    p.has_up[static_cast<size_t>(i)] = r.upf.squaredNorm() > 0.5f;
  }
  return p;
}
}  // namespace

void OnlineMagCalibrator::Propagate(int64_t t_ns, const Eigen::Vector3d& gyro_radps) {
  if (!s_.enabled || !gyro_radps.allFinite()) return;
  if (gyro_t_ns_ == INT64_MIN || t_ns < gyro_t_ns_ || t_ns - gyro_t_ns_ > kMaxGyroGapNs) {
    ++gyro_run_;
  } else {
    // First order in the step's rotation (~0.01 rad at 100 Hz): no trig.
    const Eigen::Vector3d half = 0.5 * NsToS(t_ns - gyro_t_ns_) * gyro_radps;
    gyro_q_ = gyro_q_ * Eigen::Quaterniond(1, half.x(), half.y(), half.z());
    // Each step scales the norm by sqrt(1 + |half|^2), leaving the rotation
    // as it is: normalised once it has drifted by ~0.5 % (and when a
    // reading keeps it), not at every sample.
    const double n2 = gyro_q_.coeffs().squaredNorm();
    if (!std::isfinite(n2)) {
      // A finite but absurd rate overflowed it: this run's rotations are
      // lost, the next one starts here.
      gyro_q_ = Eigen::Quaterniond::Identity();
      ++gyro_run_;
    } else if (std::abs(n2 - 1) > 1e-2) {
      gyro_q_.normalize();
    }
  }
  gyro_t_ns_ = t_ns;
}

void OnlineMagCalibrator::Update(int64_t t_ns, const Eigen::Vector3d& mag_ut,
                                 const Eigen::Vector3d& up_device) {
  // Past 1e6 uT is no magnetometer (and the buffer keeps floats).
  if (!s_.enabled || !mag_ut.allFinite() || mag_ut.cwiseAbs().maxCoeff() >= 1e6) return;
  if (first_ns_ == INT64_MIN) first_ns_ = t_ns;
  if (last_kept_ns_ != INT64_MIN && t_ns < last_kept_ns_) {
    // The clock went back: start the gates again.
    last_kept_ns_ = last_fit_ns_ = last_full_fit_ns_ = last_soft_ns_ = stale_since_ns_ = INT64_MIN;
  }
  const Eigen::Vector3d ms = soft_is_identity_ ? mag_ut : Eigen::Vector3d(q_.soft_iron * mag_ut);
  const Eigen::Vector3d v = ms - q_.offset_ut;
  const bool due =
      last_kept_ns_ == INT64_MIN || NsToS(t_ns - last_kept_ns_) >= s_.sample_interval_s;
  if (!due) return;
  const bool novel = last_kept_ns_ == INT64_MIN || (v - last_kept_).norm() >= s_.min_change_ut ||
                     NsToS(t_ns - last_kept_ns_) > 5.0;
  if (novel) {
    Reading r{ms.cast<float>(), up_device.allFinite() ? Eigen::Vector3f(up_device.cast<float>())
                                                      : Eigen::Vector3f::Zero()};
    r.t_ns = t_ns;
    if (gyro_t_ns_ != INT64_MIN && AbsDiffNs(t_ns, gyro_t_ns_) <= kMaxGyroGapNs) {
      r.gyro_q = gyro_q_.normalized().cast<float>();
      r.gyro_run = gyro_run_;
    }
    if (buffer_.size() < static_cast<size_t>(s_.buffer_size)) {
      buffer_.push_back(r);
    } else {
      buffer_[next_] = r;
      next_ = (next_ + 1) % buffer_.size();
    }
    last_kept_ = v;
    last_kept_ns_ = t_ns;
    q_.samples = static_cast<int>(buffer_.size());
  }
  if (static_cast<int>(buffer_.size()) >= s_.min_samples &&
      (last_fit_ns_ == INT64_MIN || NsToS(t_ns - last_fit_ns_) >= s_.refit_interval_s)) {
    last_fit_ns_ = t_ns;
    const bool full_due = !settled_ || last_full_fit_ns_ == INT64_MIN ||
                          NsToS(t_ns - last_full_fit_ns_) >= s_.settled_refit_interval_s;
    // Is the current offset still consistent? Every fit starts from this.
    double rms = 0, radius = 0;
    // The gyro pairs, for the check (check_pairs) and the fit.
    thread_local std::vector<Pair> pairs;
    pairs.clear();
    if (s_.check_pairs) Pairs(&pairs);
    CheckConsistency(pairs, &rms, &radius);
    if (!q_.stale) {
      stale_since_ns_ = INT64_MIN;
    } else if (stale_since_ns_ == INT64_MIN) {
      stale_since_ns_ = t_ns;
    }
    if (!full_due) ++q_.checks;
    if (full_due || q_.stale) {
      last_full_fit_ns_ = t_ns;
      const Eigen::Vector3d before = q_.offset_ut;
      const int64_t accepted = q_.accepted;
      if (!s_.check_pairs) Pairs(&pairs);
      Refit(t_ns, pairs, rms, radius);
      settled_ = q_.trusted && !q_.stale &&
                 (q_.accepted == accepted || (q_.offset_ut - before).norm() < s_.settled_move_ut);
    }
    // The soft iron refines a hard iron that holds; it never chases a
    // stale one. A candidate on probation is dropped when the hard iron
    // has since moved (by settled_move_ut) or gone stale.
    const bool soft_ok = s_.soft_iron && q_.trusted && !q_.stale && q_.accepted > 0;
    if (pending_soft_ &&
        (!soft_ok || (q_.offset_ut - pending_soft_->offset_at_fit_ut).norm() > s_.settled_move_ut))
      pending_soft_.reset();
    if (pending_soft_) TrySoftIron();
    if (soft_ok && q_.coverage >= s_.soft_min_coverage &&
        static_cast<int>(buffer_.size()) >= 2 * s_.min_samples &&
        (last_soft_ns_ == INT64_MIN || NsToS(t_ns - last_soft_ns_) >= s_.soft_refit_interval_s)) {
      last_soft_ns_ = t_ns;
      FitSoftIron();
    }
  }
}

double OnlineMagCalibrator::RadialSpread(const Eigen::Vector3d& b, double* radius) const {
  std::vector<double>& r = Scratch(buffer_.size());
  for (size_t i = 0; i < buffer_.size(); ++i) r[i] = (buffer_[i].m() - b).norm();
  return RobustSpread(&r, radius);
}

void OnlineMagCalibrator::Pairs(std::vector<Pair>* out) const {
  std::vector<Pair>& pairs = *out;
  pairs.clear();
  if (s_.pair_weight <= 0 || buffer_.size() < 2) return;
  const size_t n = buffer_.size();
  pairs.reserve(n);
  const size_t oldest = n < static_cast<size_t>(s_.buffer_size) ? 0 : next_;
  const double cos_half_min = std::cos(0.5 * s_.pair_min_angle_deg * kPi / 180);
  auto at = [&](size_t k) -> const Reading& { return buffer_[(oldest + k) % n]; };
  // Each reading with the earliest one of its run at most pair_max_gap_s
  // before it: the longest arc the gyro can still be trusted over turns
  // through the largest angle, which is what fixes the centre.
  size_t first = 0;
  for (size_t k = 1; k < n; ++k) {
    const Reading& c = at(k);
    if (c.gyro_run < 0) continue;
    while (first < k && (at(first).gyro_run != c.gyro_run || at(first).t_ns > c.t_ns ||
                         NsToS(c.t_ns - at(first).t_ns) > s_.pair_max_gap_s))
      ++first;
    if (first >= k) continue;
    const Reading& a = at(first);
    // Device frame at a -> device frame at c.
    const Eigen::Quaterniond r = c.gyro_q.cast<double>().conjugate() * a.gyro_q.cast<double>();
    if (std::abs(r.w()) > cos_half_min) continue;  // turned less than the minimum
    const Eigen::Matrix3d rot = r.toRotationMatrix();
    const Eigen::Matrix3d m = Eigen::Matrix3d::Identity() - rot;
    const Eigen::Vector3d y = c.m() - rot * a.m();
    pairs.push_back({m, y, m.transpose() * m, m.transpose() * y, rot,
                     static_cast<uint32_t>((oldest + first) % n),
                     static_cast<uint32_t>((oldest + k) % n)});
  }
}

double OnlineMagCalibrator::PairSpread(const std::vector<Pair>& pairs, const Eigen::Vector3d& b) {
  if (pairs.empty()) return 0;
  std::vector<double>& e = Scratch(pairs.size());
  for (size_t i = 0; i < pairs.size(); ++i) e[i] = (pairs[i].y - pairs[i].m * b).norm();
  return 1.4826 * Median(&e);  // norms: their spread about 0
}

bool OnlineMagCalibrator::DipWrong(const Eigen::Vector3d& b, double* median_vertical_ut,
                                   const Eigen::Matrix3d* to) const {
  // A dip of 0 is what a map without one gives: no check (at the magnetic
  // equator there is nothing to check either).
  if (!(s_.check_dip && s_.expected_field_ut > 0 && s_.expected_dip_deg != 0)) return false;
  std::vector<double>& vertical = Scratch(0);
  for (const Reading& r : buffer_) {
    if (r.upf.squaredNorm() > 0.5f)
      vertical.push_back(((to ? *to * r.m() : r.m()) - b).dot(r.up()));
  }
  if (vertical.size() < static_cast<size_t>(s_.min_samples)) return false;
  const double median = Median(&vertical);
  if (median_vertical_ut) *median_vertical_ut = median;
  const double site_up = -s_.expected_field_ut * std::sin(s_.expected_dip_deg * kPi / 180);
  return std::abs(median - site_up) > 2 * s_.stale_fraction * s_.expected_field_ut;
}

bool OnlineMagCalibrator::PairsDisagree(const std::vector<Pair>& pairs, const Eigen::Vector3d& b,
                                        double radius) const {
  if (!s_.check_pairs || pairs.size() < static_cast<size_t>(s_.min_samples)) return false;
  const double limit_ut = s_.stale_fraction * radius;
  // The correction e to b that the pairs alone ask for: Huber IRLS on
  // y - m (b + e), from its least-squares first step (w = 1, from the pairs'
  // sums). When that asks for less than half the limit the robust answer
  // usually will not reach it (a few disturbed pairs could hide more: a
  // missed detection, never a false one), and the IRLS is skipped.
  Eigen::Matrix3d h = 1e-6 * Eigen::Matrix3d::Identity();
  Eigen::Vector3d g = Eigen::Vector3d::Zero();
  for (const Pair& p : pairs) {
    h += p.mtm;
    g += p.mty - p.mtm * b;
  }
  Eigen::Vector3d e = h.ldlt().solve(g);
  if (!e.allFinite() || e.norm() <= 0.5 * limit_ut) return false;
  for (int iter = 0; iter < 5; ++iter) {
    h = 1e-6 * Eigen::Matrix3d::Identity();
    g.setZero();
    const Eigen::Vector3d at = b + e;
    for (const Pair& p : pairs) {
      const Eigen::Vector3d r = p.y - p.m * at;
      const double a = r.norm();
      const double w = a <= s_.huber_ut ? 1.0 : s_.huber_ut / a;
      h += w * p.mtm;
      g += w * (p.m.transpose() * r);
    }
    const Eigen::Vector3d step = h.ldlt().solve(g);
    if (!step.allFinite()) return false;
    e += step;
    if (step.norm() < 0.05) break;  // uT
  }
  // Only the part of e the pairs determine (to the fit's max_offset_sigma_ut,
  // the spread of the pairs' residual norms as the scale) counts: along the
  // axis the phone turned about they say nothing, and e there is noise.
  const double spread = std::max(PairSpread(pairs, b + e), 0.5);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(h);
  Eigen::Vector3d determined = Eigen::Vector3d::Zero();
  for (int k = 0; k < 3; ++k) {
    const double info = eig.eigenvalues()[k];
    if (info > 0 && spread / std::sqrt(info) <= s_.max_offset_sigma_ut) {
      const Eigen::Vector3d v = eig.eigenvectors().col(k);
      determined += v.dot(e) * v;
    }
  }
  return determined.norm() > limit_ut;
}

void OnlineMagCalibrator::CheckConsistency(const std::vector<Pair>& pairs, double* rms,
                                           double* radius) {
  *rms = RadialSpread(q_.offset_ut, radius);
  q_.residual_ut = *rms;
  const bool know_field = s_.expected_field_ut > 0;
  const double tolerance_ut = 2 * s_.stale_fraction * s_.expected_field_ut;
  const bool inconsistent =
      *rms > s_.stale_fraction * *radius ||
      (know_field && std::abs(*radius - s_.expected_field_ut) > tolerance_ut) ||
      DipWrong(q_.offset_ut, &q_.measured_vertical_ut) ||
      PairsDisagree(pairs, q_.offset_ut, *radius);
  if (inconsistent && !q_.stale) ++q_.stale_detections;
  q_.stale = inconsistent;
}

void OnlineMagCalibrator::Refit(int64_t t_ns, const std::vector<Pair>& pairs, double cur_rms,
                                double cur_radius) {
  ++q_.fits;
  const bool know_field = s_.expected_field_ut > 0;
  const double dip = s_.expected_dip_deg * kPi / 180;
  const double field_up = -s_.expected_field_ut * std::sin(dip);

  const double prior = q_.trusted && !q_.stale ? s_.trusted_prior_samples : s_.weak_prior_samples;

  // Start: the linear sphere fit |m|^2 = 2 m.b + k, regularised towards the
  // current offset where the readings leave b unobserved.
  Eigen::Matrix4d ata = Eigen::Matrix4d::Zero();
  Eigen::Vector4d aty = Eigen::Vector4d::Zero();
  for (const Reading& r : buffer_) {
    const Eigen::Vector3d m = r.m();
    const Eigen::Vector4d phi(2 * m.x(), 2 * m.y(), 2 * m.z(), 1);
    ata += phi * phi.transpose();
    aty += phi * m.squaredNorm();
  }
  const double scale =
      4 * std::max(cur_radius, s_.min_field_ut) * std::max(cur_radius, s_.min_field_ut);
  // Pair rows are in uT, the sphere's in uT^2 (about 2 |B| uT per uT).
  for (const Pair& p : pairs) {
    ata.topLeftCorner<3, 3>() += s_.pair_weight * scale * p.mtm;
    aty.head<3>() += s_.pair_weight * scale * p.mty;
  }
  const double lin_prior = std::max(prior, 1e-3) * scale;
  ata.topLeftCorner<3, 3>() += lin_prior * Eigen::Matrix3d::Identity();
  aty.head<3>() += lin_prior * q_.offset_ut;
  const Eigen::Vector4d lin = ata.ldlt().solve(aty);
  Eigen::Vector3d b = lin.head<3>();
  if (!b.allFinite()) b = q_.offset_ut;

  // With the site's field known, start on the right side of the vertical
  // (a phone turned only about the vertical fits both b_up = m_up - B_up
  // and its mirror image equally well).
  if (know_field) {
    Eigen::Vector3d up_mean = Eigen::Vector3d::Zero();
    double along = 0;
    int n_up = 0;
    for (const Reading& r : buffer_) {
      if (r.upf.squaredNorm() < 0.5f) continue;
      const Eigen::Vector3d up_device = r.up();
      up_mean += up_device;
      along += (r.m() - b).dot(up_device);
      ++n_up;
    }
    if (n_up > 0 && up_mean.norm() > 0.5 * n_up) {
      b += up_mean.normalized() * (along / n_up - field_up);
    }
  }

  // Gauss-Newton on (b, |B|, B_up), Huber-weighted.
  double radius = 0, up_sum = 0;
  int up_n = 0;
  for (const Reading& r : buffer_) {
    const Eigen::Vector3d d = r.m() - b;
    radius += d.norm();
    if (r.upf.squaredNorm() > 0.5f) {
      up_sum += d.dot(r.up());
      ++up_n;
    }
  }
  radius /= static_cast<double>(buffer_.size());
  double up = up_n ? up_sum / up_n : 0;
  constexpr double kUpWeight = 0.5;  // the AHRS vertical is noisier than |m|
  Eigen::Matrix<double, 5, 5> h;
  auto huber = [this](double res) {
    const double a = std::abs(res);
    return a <= s_.huber_ut ? 1.0 : s_.huber_ut / a;
  };
  FitPoints& pts = Points(buffer_);
  for (int iter = 0; iter < 8; ++iter) {
    pts.dx = pts.mx - b.x();
    pts.dy = pts.my - b.y();
    pts.dz = pts.mz - b.z();
    pts.norm = (pts.dx.square() + pts.dy.square() + pts.dz.square()).sqrt();
    // Each row's Jacobian is (j_b, -1, 0) for |m - b| - |B| and (-up, 0, -1)
    // for the vertical component - B_up. The normal equations are summed
    // by block, and only their lower triangle (all that LDLT reads): the
    // same products in the same order as with whole 5-vectors.
    double h00 = 0, h10 = 0, h11 = 0, h20 = 0, h21 = 0, h22 = 0;
    double h30 = 0, h31 = 0, h32 = 0, h33 = 0, h40 = 0, h41 = 0, h42 = 0, h44 = 0;
    double g0 = 0, g1 = 0, g2 = 0, g3 = 0, g4 = 0;
    for (Eigen::Index i = 0; i < pts.norm.size(); ++i) {
      const double n = pts.norm[i];
      if (n < 1e-9) continue;
      const double dx = pts.dx[i], dy = pts.dy[i], dz = pts.dz[i];
      const double res = n - radius;
      const double w = huber(res);
      const double inv = -1 / n;
      const double j0 = inv * dx, j1 = inv * dy, j2 = inv * dz;  // d |m - b| / d b
      const double wj0 = w * j0, wj1 = w * j1, wj2 = w * j2;
      h00 += wj0 * j0, h10 += wj1 * j0, h11 += wj1 * j1;
      h20 += wj2 * j0, h21 += wj2 * j1, h22 += wj2 * j2;
      h30 -= wj0, h31 -= wj1, h32 -= wj2, h33 += w;
      g0 += wj0 * res, g1 += wj1 * res, g2 += wj2 * res, g3 -= w * res;
      if (pts.has_up[static_cast<size_t>(i)]) {
        const double ux = pts.ux[i], uy = pts.uy[i], uz = pts.uz[i];
        const double res_up = (dx * ux + dy * uy) + dz * uz - up;
        const double wu = kUpWeight * huber(res_up);
        const double wju0 = wu * -ux, wju1 = wu * -uy, wju2 = wu * -uz;
        h00 -= wju0 * ux, h10 -= wju1 * ux, h11 -= wju1 * uy;
        h20 -= wju2 * ux, h21 -= wju2 * uy, h22 -= wju2 * uz;
        h40 -= wju0, h41 -= wju1, h42 -= wju2, h44 += wu;
        g0 += wju0 * res_up, g1 += wju1 * res_up, g2 += wju2 * res_up, g4 -= wu * res_up;
      }
    }
    h << h00, h10, h20, h30, h40,  //
        h10, h11, h21, h31, h41,   //
        h20, h21, h22, h32, h42,   //
        h30, h31, h32, h33, 0,     //
        h40, h41, h42, 0, h44;
    Eigen::Matrix<double, 5, 1> g;
    g << g0, g1, g2, g3, g4;
    // The pairs' residual norms first, their square roots two at a time.
    pts.pair_norm.resize(static_cast<Eigen::Index>(pairs.size()));
    for (size_t k = 0; k < pairs.size(); ++k)
      pts.pair_norm[static_cast<Eigen::Index>(k)] =
          (pairs[k].y - Times(pairs[k].m, b)).squaredNorm();
    pts.pair_norm = pts.pair_norm.sqrt();
    for (size_t k = 0; k < pairs.size(); ++k) {
      const Pair& p = pairs[k];
      const double a = pts.pair_norm[static_cast<Eigen::Index>(k)];  // d e / d b = -p.m
      const double hw = s_.pair_weight * (a <= s_.huber_ut ? 1.0 : s_.huber_ut / a);
      h.topLeftCorner<3, 3>() += hw * p.mtm;
      g.head<3>() -= hw * (p.mty - Times(p.mtm, b));
    }
    const double offset_w = std::max(prior, 1e-6);
    for (int k = 0; k < 3; ++k) {
      h(k, k) += offset_w;
      g[k] += offset_w * (b[k] - q_.offset_ut[k]);
    }
    const double field_w = know_field ? s_.field_prior_samples : 1e-6;
    h(3, 3) += field_w;
    g[3] += field_w * (radius - (know_field ? s_.expected_field_ut : radius));
    h(4, 4) += field_w + (up_n ? 0 : 1e-3);
    g[4] += field_w * (up - (know_field ? field_up : up));
    const Eigen::Matrix<double, 5, 1> step = h.ldlt().solve(-g);
    if (!step.allFinite()) break;
    b += step.head<3>();
    radius += step[3];
    up += step[4];
    if (step.norm() < 1e-2) break;  // uT: far below the noise
  }

  // Coverage of the directions (diagnostic and gate).
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const Reading& r : buffer_) {
    const Eigen::Vector3d u = (r.m() - b).normalized();
    cov += u * u.transpose();
    mean += u;
  }
  const double n = static_cast<double>(buffer_.size());
  cov = cov / n - (mean / n) * (mean / n).transpose();
  const Eigen::Vector3d ev = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvalues();
  q_.coverage = ev[2] > 1e-12 ? std::max(0.0, ev[0]) / ev[2] : 0;

  double new_radius = 0;
  const double new_rms = b.allFinite() ? RadialSpread(b, &new_radius) : 1e300;
  const bool pair_gate_lapsed =
      stale_since_ns_ != INT64_MIN && NsToS(t_ns - stale_since_ns_) >= s_.pair_gate_timeout_s;
  // How well the data (and priors) determine b: its standard deviation
  // along the worst direction, from the Gauss-Newton information (b traded
  // against |B| and B_up included) with the robust spread as the residual
  // scale.
  const Eigen::Matrix<double, 5, 5> b_cov = h.ldlt().solve(Eigen::Matrix<double, 5, 5>::Identity());
  const double max_var =
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(b_cov.topLeftCorner<3, 3>()).eigenvalues()[2];
  const double sigma_ut =
      std::isfinite(max_var) && max_var > 0 ? std::max(new_rms, 0.5) * std::sqrt(max_var) : 1e300;
  const bool valid =
      b.allFinite() && new_radius >= s_.min_field_ut && new_radius <= s_.max_field_ut &&
      new_rms <= s_.max_residual_fraction * new_radius &&
      (!know_field || std::abs(new_radius - s_.expected_field_ut) <=
                          2 * s_.stale_fraction * s_.expected_field_ut) &&
      // a fit the dip or pair check would call stale at once
      // (the pairs' veto lapses after pair_gate_timeout_s)
      !DipWrong(b, nullptr) && (pair_gate_lapsed || !PairsDisagree(pairs, b, new_radius));
  // The prior already weighs the current offset; the data (radial spread
  // and gyro pairs together) must not get worse.
  if (!valid || sigma_ut > s_.max_offset_sigma_ut) return;
  if (new_rms + PairSpread(pairs, b) > cur_rms + PairSpread(pairs, q_.offset_ut) + 0.5) return;
  ++q_.accepted;
  stale_since_ns_ = INT64_MIN;
  q_.offset_ut = b;
  q_.field_ut = new_radius;
  q_.vertical_ut = up;
  q_.residual_ut = new_rms;
  q_.trusted = true;
  q_.stale = false;
  if (q_.converged_at_s < 0) q_.converged_at_s = NsToS(t_ns - first_ns_);
}

namespace {
// A basis of the symmetric trace-free 3x3 matrices: S = S0 + sum e_k B_k.
const std::array<Eigen::Matrix3d, 5>& TraceFreeBasis() {
  static const std::array<Eigen::Matrix3d, 5> basis = [] {
    std::array<Eigen::Matrix3d, 5> b;
    for (auto& m : b) m.setZero();
    b[0](0, 0) = 1, b[0](2, 2) = -1;
    b[1](1, 1) = 1, b[1](2, 2) = -1;
    b[2](0, 1) = b[2](1, 0) = 1;
    b[3](0, 2) = b[3](2, 0) = 1;
    b[4](1, 2) = b[4](2, 1) = 1;
    return b;
  }();
  return basis;
}
}  // namespace

void OnlineMagCalibrator::FitSoftIron() {
  ++q_.soft_fits;
  const size_t n = buffer_.size();
  // The readings before the current correction, p = S0^-1 m.
  const Eigen::Matrix3d s0 = q_.soft_iron;
  const Eigen::Matrix3d s0_inv = s0.inverse();
  std::vector<Eigen::Vector3d> p(n);
  for (size_t i = 0; i < n; ++i) p[i] = s0_inv * buffer_[i].m();
  std::vector<Pair> pairs;
  Pairs(&pairs);
  // The data's spread at (S, b): robust radial spread plus the pairs'.
  auto spread = [&](const Eigen::Matrix3d& s, const Eigen::Vector3d& b, double* radius) {
    std::vector<double> r(n);
    for (size_t i = 0; i < n; ++i) r[i] = (s * p[i] - b).norm();
    double total = RobustSpread(&r, radius);
    if (!pairs.empty()) {
      std::vector<double> e(pairs.size());
      for (size_t k = 0; k < pairs.size(); ++k) {
        const Pair& q = pairs[k];
        e[k] = (s * p[q.j] - q.rot * (s * p[q.i]) - q.m * b).norm();
      }
      total += 1.4826 * Median(&e);
    }
    return total;
  };
  double cur_radius = 0;
  const double cur_spread = spread(s0, q_.offset_ut, &cur_radius);

  // Gauss-Newton on (e, b, |B|, B_up), Huber-weighted, as Refit.
  const auto& basis = TraceFreeBasis();
  using Vec = Eigen::Matrix<double, 10, 1>;
  using Mat = Eigen::Matrix<double, 10, 10>;
  Eigen::Matrix3d s = s0;
  Eigen::Vector3d b = q_.offset_ut;
  double radius = cur_radius;
  double up = q_.vertical_ut;
  const bool know_field = s_.expected_field_ut > 0;
  const double field_up = -s_.expected_field_ut * std::sin(s_.expected_dip_deg * kPi / 180);
  const double kUpWeight = 0.5;
  const double e_prior = s_.soft_prior_samples * cur_radius * cur_radius;

  Eigen::Matrix<double, 5, 1> e = Eigen::Matrix<double, 5, 1>::Zero();
  Mat h;
  for (int iter = 0; iter < 6; ++iter) {
    h.setZero();
    Vec g = Vec::Zero();
    auto huber = [&](double a) { return a <= s_.huber_ut ? 1.0 : s_.huber_ut / a; };
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d d = s * p[i] - b;
      const double norm = d.norm();
      if (norm < 1e-9) continue;
      const Eigen::Vector3d u = d / norm;
      Vec j;
      for (int k = 0; k < 5; ++k) j[k] = u.dot(basis[k] * p[i]);
      j.segment<3>(5) = -u;
      j[8] = -1, j[9] = 0;
      const double res = norm - radius;
      const double w = huber(std::abs(res));
      h += w * j * j.transpose();
      g += w * j * res;
      const Eigen::Vector3d ud = buffer_[i].up();
      if (ud.squaredNorm() > 0.5) {
        for (int k = 0; k < 5; ++k) j[k] = ud.dot(basis[k] * p[i]);
        j.segment<3>(5) = -ud;
        j[8] = 0, j[9] = -1;
        const double res_up = d.dot(ud) - up;
        const double w_up = kUpWeight * huber(std::abs(res_up));
        h += w_up * j * j.transpose();
        g += w_up * j * res_up;
      }
    }
    for (const Pair& q : pairs) {
      const Eigen::Vector3d res = s * p[q.j] - q.rot * (s * p[q.i]) - q.m * b;
      Eigen::Matrix<double, 3, 10> j = Eigen::Matrix<double, 3, 10>::Zero();
      for (int k = 0; k < 5; ++k) j.col(k) = basis[k] * p[q.j] - q.rot * (basis[k] * p[q.i]);
      j.block<3, 3>(0, 5) = -q.m;
      const double w = s_.pair_weight * huber(res.norm());
      h += w * j.transpose() * j;
      g += w * j.transpose() * res;
    }
    for (int k = 0; k < 5; ++k) {
      h(k, k) += std::max(e_prior, 1e-6);
      g[k] += std::max(e_prior, 1e-6) * e[k];
    }
    const double b_prior = std::max(s_.trusted_prior_samples, 1e-6);
    for (int k = 0; k < 3; ++k) {
      h(5 + k, 5 + k) += b_prior;
      g[5 + k] += b_prior * (b[k] - q_.offset_ut[k]);
    }
    const double field_w = know_field ? s_.field_prior_samples : 1e-6;
    h(8, 8) += field_w;
    g[8] += field_w * (radius - (know_field ? s_.expected_field_ut : radius));
    h(9, 9) += field_w + 1e-3;
    g[9] += field_w * (up - (know_field ? field_up : up));
    const Vec step = h.ldlt().solve(-g);
    if (!step.allFinite()) return;
    e += step.head<5>();
    s = s0;
    for (int k = 0; k < 5; ++k) s += e[k] * basis[k];
    b += step.segment<3>(5);
    radius += step[8];
    up += step[9];
    if (step.norm() < 1e-4) break;
  }
  if (!s.allFinite() || !b.allFinite()) return;
  // How well the motion determines S: the standard deviation of its worst
  // direction, as for b in Refit, from the data alone (S's own prior out:
  // it would vouch for what the readings leave unobserved).
  Mat h_data = h;
  for (int k = 0; k < 5; ++k) h_data(k, k) -= std::max(e_prior, 1e-6);
  const Mat cov = h_data.ldlt().solve(Mat::Identity());
  const double max_var =
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 5, 5>>(cov.topLeftCorner<5, 5>())
          .eigenvalues()[4];
  // q_.residual_ut: the radial spread at the current offset, from this
  // update's check or fit.
  const double sigma = std::isfinite(max_var) && max_var > 0
                           ? std::max(q_.residual_ut, 0.5) * std::sqrt(max_var)
                           : 1e300;
  if (sigma > s_.soft_max_sigma) return;
  // Axes within the bound of their mean (a phone's soft iron is a few %).
  const Eigen::Vector3d axes = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(s).eigenvalues();
  const double mean_axis = axes.mean();
  if (!(axes[0] > 0 && axes[2] / mean_axis <= s_.soft_max_axis_ratio &&
        mean_axis / axes[0] <= s_.soft_max_axis_ratio))
    return;
  double new_radius = 0;
  const double new_spread = spread(s, b, &new_radius);
  if (!(new_spread < cur_spread)) return;
  if (new_radius < s_.min_field_ut || new_radius > s_.max_field_ut) return;
  if (know_field &&
      std::abs(new_radius - s_.expected_field_ut) > 2 * s_.stale_fraction * s_.expected_field_ut)
    return;
  // On probation: it must also explain the readings that come after it.
  pending_soft_ = PendingSoftIron{s, b, up, buffer_[(next_ + n - 1) % n].t_ns, q_.offset_ut};
}

void OnlineMagCalibrator::TrySoftIron() {
  const PendingSoftIron c = *pending_soft_;
  const Eigen::Matrix3d s0_inv = q_.soft_iron.inverse();
  std::vector<double> cur, cand;
  for (const Reading& r : buffer_) {
    if (r.t_ns <= c.fitted_to_ns) continue;
    cur.push_back((r.m() - q_.offset_ut).norm());
    cand.push_back((c.s * (s0_inv * r.m()) - c.b).norm());
  }
  if (cur.size() < static_cast<size_t>(s_.min_samples)) return;
  pending_soft_.reset();
  const double cur_spread = RobustSpread(&cur), new_spread = RobustSpread(&cand);
  if (!(new_spread <= (1 - s_.soft_min_gain) * cur_spread &&
        cur_spread - new_spread >= s_.soft_min_gain_ut))
    return;
  // A candidate the dip check would call stale at once is not taken.
  const Eigen::Matrix3d to_new = c.s * s0_inv;
  if (DipWrong(c.b, nullptr, &to_new)) return;
  // Take it: the buffer (and the last kept reading) move to the new S.
  for (Reading& r : buffer_) r.mf = (c.s * (s0_inv * r.m())).cast<float>();
  last_kept_ = c.s * (s0_inv * (last_kept_ + q_.offset_ut)) - c.b;
  ++q_.soft_accepted;
  q_.soft_iron = c.s;
  soft_is_identity_ = false;
  q_.offset_ut = c.b;
  q_.vertical_ut = c.up;
  q_.residual_ut = RadialSpread(c.b, &q_.field_ut);
}

void OnlineMagCalibrator::SaveSoftIronState(StateWriter* w) const {
  (*w)(q_.soft_iron, q_.soft_fits, q_.soft_accepted, last_soft_ns_);
  const PendingSoftIron none{Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(), 0, 0,
                             Eigen::Vector3d::Zero()};
  const PendingSoftIron& c = pending_soft_.value_or(none);
  (*w)(static_cast<uint8_t>(pending_soft_.has_value()), c.s, c.b, c.up, c.fitted_to_ns,
       c.offset_at_fit_ut);
}

void OnlineMagCalibrator::LoadSoftIronState(StateReader* r) {
  (*r)(q_.soft_iron, q_.soft_fits, q_.soft_accepted, last_soft_ns_);
  uint8_t pending = 0;
  PendingSoftIron c{};
  (*r)(pending, c.s, c.b, c.up, c.fitted_to_ns, c.offset_at_fit_ut);
  // S, and a candidate's, must be what a fit can give: symmetric, finite,
  // well conditioned.
  auto plausible = [](const Eigen::Matrix3d& m) {
    if (!m.allFinite() || (m - m.transpose()).norm() >= 1e-9) return false;
    const Eigen::Vector3d axes = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(m).eigenvalues();
    return axes[0] > 0.25 && axes[2] < 4;
  };
  r->Require(pending <= 1 && plausible(c.s) && c.b.allFinite() && std::isfinite(c.up) &&
             c.offset_at_fit_ut.allFinite());
  r->Require(plausible(q_.soft_iron) && q_.soft_fits >= q_.soft_accepted && q_.soft_accepted >= 0);
  pending_soft_.reset();
  if (pending == 1) pending_soft_ = c;
  // A soft fit stamped after the last check is damage: fit at the next one.
  if (last_soft_ns_ != INT64_MIN && last_soft_ns_ > last_fit_ns_) last_soft_ns_ = INT64_MIN;
  soft_is_identity_ = q_.soft_iron == Eigen::Matrix3d::Identity();
}

template <typename Self, typename Archive>
void OnlineMagCalibrator::Serialize(Self& self, Archive& a) {
  auto& q = self.q_;
  a(q.offset_ut, q.field_ut, q.vertical_ut, q.residual_ut, q.coverage, q.fits, q.accepted,
    q.stale_detections, q.trusted, q.stale, q.converged_at_s, self.buffer_);
  a.template As<uint64_t>(self.next_);
  a(self.last_kept_, self.last_kept_ns_, self.last_fit_ns_, self.first_ns_);
}

void OnlineMagCalibrator::SaveState(StateWriter* w) const { Serialize(*this, *w); }

namespace {
struct GyroTag {
  Eigen::Quaterniond q;
  int64_t t_ns, run;
  template <typename Self, typename Archive>
  static void Serialize(Self& self, Archive& a) {
    a(self.q, self.t_ns, self.run);
  }
};
}  // namespace

void OnlineMagCalibrator::SaveGyroState(StateWriter* w) const {
  std::vector<GyroTag> tags;
  tags.reserve(buffer_.size());
  for (const Reading& r : buffer_) tags.push_back({r.gyro_q.cast<double>(), r.t_ns, r.gyro_run});
  (*w)(gyro_q_, gyro_t_ns_, gyro_run_, tags);
}

void OnlineMagCalibrator::LoadGyroState(StateReader* r) {
  std::vector<GyroTag> tags;
  (*r)(gyro_q_, gyro_t_ns_, gyro_run_, tags);
  // A buffer cut to a smaller setting kept its first readings.
  r->Require(gyro_q_.coeffs().allFinite() && tags.size() >= buffer_.size());
  if (r->failed()) return;
  for (size_t i = 0; i < buffer_.size(); ++i) {
    // A unit quaternion (kept in floats): anything else is damage.
    r->Require(tags[i].q.coeffs().allFinite() && std::abs(tags[i].q.norm() - 1) < 1e-3);
    buffer_[i].gyro_q = tags[i].q.cast<float>();
    buffer_[i].t_ns = tags[i].t_ns;
    buffer_[i].gyro_run = tags[i].run;
  }
}

void OnlineMagCalibrator::LoadState(StateReader* r) {
  Serialize(*this, *r);
  // A snapshot from a larger buffer setting keeps what fits.
  const size_t cap = static_cast<size_t>(s_.buffer_size);
  if (buffer_.size() > cap) buffer_.resize(cap);
  r->Require(q_.offset_ut.allFinite() && std::isfinite(q_.field_ut));
  // Doubles past a float's range would come back infinite.
  for (const Reading& k : buffer_) r->Require(k.mf.allFinite() && k.upf.allFinite());
  q_.samples = static_cast<int>(buffer_.size());
  next_ = buffer_.size() < cap || buffer_.empty() ? 0 : next_ % buffer_.size();
}

MagCalibrationChain::MagCalibrationChain(std::optional<MagCalibration> stored,
                                         const OnlineMagSettings& settings)
    : stored_(std::move(stored)), enabled_(settings.enabled), online_(settings) {
  online_.Reset(Eigen::Vector3d::Zero(), stored_.has_value());
}

Eigen::Vector3d MagCalibrationChain::Apply(int64_t t_ns, const Eigen::Vector3d& raw_ut,
                                           const Eigen::Vector3d& up, double* recalibrated_ut) {
  *recalibrated_ut = 0;
  const Eigen::Vector3d m = stored_ ? stored_->Apply(raw_ut) : raw_ut;
  if (!enabled_) return m;
  online_.Update(t_ns, m, up);
  // Refits that barely move the offset are not news to the AHRS (its field
  // reference, and so its disturbance rejection, stays); many small ones
  // add up until they are.
  constexpr double kReportUt = 2.0;
  const double moved = (online_.quality().offset_ut - reported_ut_).norm();
  if (moved > kReportUt) {
    *recalibrated_ut = moved;
    reported_ut_ = online_.quality().offset_ut;
  }
  return online_.Apply(m);
}

std::optional<MagCalibration> MagCalibrationChain::Current() const {
  if (!enabled_ || online_.quality().accepted == 0) return stored_;
  // S A (m - b) - d = S A (m - (b + (S A)^-1 d)).
  MagCalibration c = stored_.value_or(MagCalibration{});
  c.soft_iron_inv = online_.quality().soft_iron * c.soft_iron_inv;
  c.hard_iron_ut += c.soft_iron_inv.inverse() * online_.quality().offset_ut;
  c.field_ut = online_.quality().field_ut;
  return c;
}

}  // namespace headway::calib
