#include "core/calib/online_mag_calibration.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Cholesky"
#include "Eigen/Eigenvalues"
#include "core/geometry.h"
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
  last_kept_ns_ = last_fit_ns_ = first_ns_ = INT64_MIN;
}

void OnlineMagCalibrator::Update(int64_t t_ns, const Eigen::Vector3d& mag_ut,
                                 const Eigen::Vector3d& up_device) {
  if (!s_.enabled || !mag_ut.allFinite()) return;
  if (first_ns_ == INT64_MIN) first_ns_ = t_ns;
  if (last_kept_ns_ != INT64_MIN && t_ns < last_kept_ns_) {
    last_kept_ns_ = last_fit_ns_ = INT64_MIN;  // the clock went back: start the gates again
  }
  const Eigen::Vector3d v = mag_ut - q_.offset_ut;
  const bool due =
      last_kept_ns_ == INT64_MIN || NsToS(t_ns - last_kept_ns_) >= s_.sample_interval_s;
  if (!due) return;
  const bool novel = last_kept_ns_ == INT64_MIN || (v - last_kept_).norm() >= s_.min_change_ut ||
                     NsToS(t_ns - last_kept_ns_) > 5.0;
  if (novel) {
    Reading r{mag_ut, up_device.allFinite() ? up_device : Eigen::Vector3d::Zero()};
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
    Refit(t_ns);
  }
}

double OnlineMagCalibrator::RadialSpread(const Eigen::Vector3d& b, double* radius) const {
  std::vector<double> r(buffer_.size());
  for (size_t i = 0; i < buffer_.size(); ++i) r[i] = (buffer_[i].m - b).norm();
  auto median = [](std::vector<double>* v) {
    const auto mid = v->begin() + static_cast<std::ptrdiff_t>(v->size() / 2);
    std::nth_element(v->begin(), mid, v->end());
    return *mid;
  };
  const double med = median(&r);
  for (double& x : r) x = std::abs(x - med);
  if (radius) *radius = med;
  return 1.4826 * median(&r);
}

void OnlineMagCalibrator::Refit(int64_t t_ns) {
  ++q_.fits;
  const bool know_field = s_.expected_field_ut > 0;
  const double dip = s_.expected_dip_deg * kPi / 180;
  const double field_up = -s_.expected_field_ut * std::sin(dip);

  // Is the current offset still consistent?
  double cur_radius = 0;
  const double cur_rms = RadialSpread(q_.offset_ut, &cur_radius);
  q_.residual_ut = cur_rms;
  const bool inconsistent = cur_rms > s_.stale_fraction * cur_radius ||
                            (know_field && std::abs(cur_radius - s_.expected_field_ut) >
                                               2 * s_.stale_fraction * s_.expected_field_ut);
  if (inconsistent && !q_.stale) ++q_.stale_detections;
  q_.stale = inconsistent;
  const double prior = q_.trusted && !q_.stale ? s_.trusted_prior_samples : s_.weak_prior_samples;

  // Start: the linear sphere fit |m|^2 = 2 m.b + k, regularised towards the
  // current offset where the readings leave b unobserved.
  Eigen::Matrix4d ata = Eigen::Matrix4d::Zero();
  Eigen::Vector4d aty = Eigen::Vector4d::Zero();
  for (const Reading& r : buffer_) {
    const Eigen::Vector4d phi(2 * r.m.x(), 2 * r.m.y(), 2 * r.m.z(), 1);
    ata += phi * phi.transpose();
    aty += phi * r.m.squaredNorm();
  }
  const double scale =
      4 * std::max(cur_radius, s_.min_field_ut) * std::max(cur_radius, s_.min_field_ut);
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
      if (r.up.squaredNorm() < 0.5) continue;
      up_mean += r.up;
      along += (r.m - b).dot(r.up);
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
    radius += (r.m - b).norm();
    if (r.up.squaredNorm() > 0.5) {
      up_sum += (r.m - b).dot(r.up);
      ++up_n;
    }
  }
  radius /= static_cast<double>(buffer_.size());
  double up = up_n ? up_sum / up_n : 0;
  constexpr double kUpWeight = 0.5;  // the AHRS vertical is noisier than |m|
  for (int iter = 0; iter < 8; ++iter) {
    Eigen::Matrix<double, 5, 5> h = Eigen::Matrix<double, 5, 5>::Zero();
    Eigen::Matrix<double, 5, 1> g = Eigen::Matrix<double, 5, 1>::Zero();
    auto add = [&](const Eigen::Matrix<double, 5, 1>& j, double res, double w) {
      const double a = std::abs(res);
      const double hw = a <= s_.huber_ut ? 1.0 : s_.huber_ut / a;
      h += w * hw * j * j.transpose();
      g += w * hw * j * res;
    };
    for (const Reading& r : buffer_) {
      const Eigen::Vector3d d = r.m - b;
      const double n = d.norm();
      if (n < 1e-9) continue;
      Eigen::Matrix<double, 5, 1> j;
      j << -d / n, -1, 0;
      add(j, n - radius, 1.0);
      if (r.up.squaredNorm() > 0.5) {
        j << -r.up, 0, -1;
        add(j, d.dot(r.up) - up, kUpWeight);
      }
    }
    for (int k = 0; k < 3; ++k) {
      Eigen::Matrix<double, 5, 1> j = Eigen::Matrix<double, 5, 1>::Zero();
      j[k] = 1;
      h += std::max(prior, 1e-6) * j * j.transpose();
      g += std::max(prior, 1e-6) * j * (b[k] - q_.offset_ut[k]);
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
    if (step.norm() < 1e-3) break;
  }

  // Coverage of the directions (diagnostic and gate).
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const Reading& r : buffer_) {
    const Eigen::Vector3d u = (r.m - b).normalized();
    cov += u * u.transpose();
    mean += u;
  }
  const double n = static_cast<double>(buffer_.size());
  cov = cov / n - (mean / n) * (mean / n).transpose();
  const Eigen::Vector3d ev = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvalues();
  q_.coverage = ev[2] > 1e-12 ? std::max(0.0, ev[0]) / ev[2] : 0;

  double new_radius = 0;
  const double new_rms = b.allFinite() ? RadialSpread(b, &new_radius) : 1e300;
  const bool valid = b.allFinite() && new_radius >= s_.min_field_ut &&
                     new_radius <= s_.max_field_ut &&
                     new_rms <= s_.max_residual_fraction * new_radius &&
                     (!know_field || std::abs(new_radius - s_.expected_field_ut) <=
                                         2 * s_.stale_fraction * s_.expected_field_ut);
  // The prior already weighs the current offset; the data must not get worse.
  if (!valid || new_rms > cur_rms + 0.5) return;
  ++q_.accepted;
  q_.offset_ut = b;
  q_.field_ut = new_radius;
  q_.vertical_ut = up;
  q_.residual_ut = new_rms;
  q_.trusted = true;
  q_.stale = false;
  if (q_.converged_at_s < 0) q_.converged_at_s = NsToS(t_ns - first_ns_);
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

void OnlineMagCalibrator::LoadState(StateReader* r) {
  Serialize(*this, *r);
  // A snapshot from a larger buffer setting keeps what fits.
  const size_t cap = static_cast<size_t>(s_.buffer_size);
  if (buffer_.size() > cap) buffer_.resize(cap);
  r->Require(q_.offset_ut.allFinite() && std::isfinite(q_.field_ut));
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
  // A(m - b) - d = A(m - (b + A^-1 d)).
  MagCalibration c = stored_.value_or(MagCalibration{});
  c.hard_iron_ut += c.soft_iron_inv.inverse() * online_.quality().offset_ut;
  c.field_ut = online_.quality().field_ut;
  return c;
}

}  // namespace headway::calib
