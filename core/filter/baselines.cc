#include "core/filter/baselines.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "core/geometry.h"

namespace headway::filter {
namespace {

// Radii holding 67 % and 95 % of an isotropic 2D Gaussian of 1-sigma s.
constexpr double kR67PerSigma = 1.4890;  // sqrt(-2 ln 0.33)
constexpr double kR95PerSigma = 2.4477;  // sqrt(-2 ln 0.05)

bool NonNegative(std::initializer_list<double> values) {
  for (double v : values) {
    if (!(v >= 0) || !std::isfinite(v)) return false;
  }
  return true;
}

}  // namespace

// ------------------------------------------------------------------ OPF --

bool OpfSettings::IsValid(std::string* error) const {
  if (particles < 1 || particles > 100000) {
    *error = "particles must be in [1, 100000]";
  } else if (!NonNegative({init_heading_sigma_rad, step_heading_sigma_rad, heading_walk_sigma_rad,
                           step_length_sigma_m})) {
    *error = "noise settings must be >= 0";
  } else if (!(fix_sigma_floor_m > 0 && recovery_sigma_m > 0)) {
    *error = "fix_sigma_floor_m and recovery_sigma_m must be > 0";
  } else if (!(resample_fraction >= 0 && resample_fraction <= 1)) {
    *error = "resample_fraction must be in [0, 1]";
  } else {
    return true;
  }
  return false;
}

Opf::Opf(const MapContext* map, const OpfSettings& settings)
    : map_(map), s_(settings), rng_(settings.seed) {
  for (auto* v : {&x_, &y_, &offset_, &heading_, &w_, &nx_, &ny_, &noffset_, &nheading_, &dist_})
    v->resize(s_.particles);
}

void Opf::Seed(const Eigen::Vector2d& centre_in, double sigma_m, double offset_mean_rad,
               bool wall_check) {
  const Eigen::Vector2d centre = map_->NearestFree(centre_in, 20.0).value_or(centre_in);
  const float w = 1.0f / s_.particles;
  for (int i = 0; i < s_.particles; ++i) {
    Eigen::Vector2d p = centre;
    for (int attempt = 0; attempt < 8; ++attempt) {
      const Eigen::Vector2d q =
          centre + sigma_m * Eigen::Vector2d(rng_.Gaussian(), rng_.Gaussian());
      if (map_->IsFree(static_cast<float>(q.x()), static_cast<float>(q.y())) &&
          !(wall_check && map_->walls.Crosses(centre, q))) {
        p = q;
        break;
      }
    }
    x_[i] = static_cast<float>(p.x());
    y_[i] = static_cast<float>(p.y());
    offset_[i] = static_cast<float>(offset_mean_rad + s_.init_heading_sigma_rad * rng_.Gaussian());
    heading_[i] = 0;
    w_[i] = w;
  }
  initialised_ = true;
  UpdateEstimate();
}

void Opf::Initialize(const PoseInput& pose) {
  Seed(pose.xy_m, pose.sigma_m, 0, /*wall_check=*/true);
}

void Opf::Normalise() {
  double sum = 0, sum2 = 0;
  for (float w : w_) sum += w;
  if (!(sum > 0)) return;
  const float inv = static_cast<float>(1 / sum);
  for (float& w : w_) {
    w *= inv;
    sum2 += static_cast<double>(w) * w;
  }
  if (1 / sum2 >= s_.resample_fraction * s_.particles) return;
  // Systematic resampling.
  const int n = s_.particles;
  const double step = 1.0 / n;
  double u = rng_.Uniform() * step, c = w_[0];
  int j = 0;
  for (int i = 0; i < n; ++i) {
    while (u > c && j < n - 1) c += w_[++j];
    nx_[i] = x_[j];
    ny_[i] = y_[j];
    noffset_[i] = offset_[j];
    nheading_[i] = heading_[j];
    u += step;
  }
  x_.swap(nx_);
  y_.swap(ny_);
  offset_.swap(noffset_);
  heading_.swap(nheading_);
  std::fill(w_.begin(), w_.end(), static_cast<float>(step));
}

void Opf::UpdateEstimate() {
  double sx = 0, sy = 0, hs = 0, hc = 0, b = 0, w = 0;
  for (int i = 0; i < s_.particles; ++i) {
    w += w_[i];
    sx += w_[i] * x_[i];
    sy += w_[i] * y_[i];
    hs += w_[i] * std::sin(heading_[i]);
    hc += w_[i] * std::cos(heading_[i]);
    b += w_[i] * offset_[i];
  }
  FilterEstimate& e = estimate_;
  e.initialised = initialised_;
  if (!(w > 0)) return;
  e.xy_m = Eigen::Vector2d(sx / w, sy / w);
  e.heading_rad = std::atan2(hs, hc);
  const double r = std::min(1.0, std::hypot(hs, hc) / w);
  e.heading_std_rad = r > 1e-9 ? std::sqrt(-2 * std::log(r)) : kPi;
  e.heading_bias_rad = b / w;
  int n = 0;
  for (int i = 0; i < s_.particles; ++i) {
    if (w_[i] <= 0) continue;
    dist_[n++] =
        std::hypot(x_[i] - static_cast<float>(e.xy_m.x()), y_[i] - static_cast<float>(e.xy_m.y()));
  }
  e.particles = n;
  auto quantile = [&](double q) {
    const int k = std::min(n - 1, static_cast<int>(q * n));
    std::nth_element(dist_.begin(), dist_.begin() + k, dist_.begin() + n);
    return static_cast<double>(dist_[k]);
  };
  e.radius67_m = quantile(0.67);
  e.radius95_m = quantile(0.95);
}

void Opf::OnStep(const StepInput& st) {
  if (!initialised_) return;
  ++counters_.steps;
  const float h0 = static_cast<float>(st.heading_rad), len = static_cast<float>(st.length_m);
  const float sh = static_cast<float>(s_.step_heading_sigma_rad);
  const float sl = static_cast<float>(s_.step_length_sigma_m);
  const float sw = static_cast<float>(s_.heading_walk_sigma_rad);
  const Eigen::Vector2d last = estimate_.xy_m;
  const double last_offset = estimate_.heading_bias_rad;
  double alive = 0;
  for (int i = 0; i < s_.particles; ++i) {
    const float th = h0 + offset_[i] + sh * rng_.FastGaussian();
    const float l = std::max(0.0f, len + sl * rng_.FastGaussian());
    const float nx = x_[i] + l * std::sin(th), ny = y_[i] + l * std::cos(th);
    if (w_[i] > 0 && (!map_->IsFree(nx, ny) || map_->walls.Crosses(Eigen::Vector2d(x_[i], y_[i]),
                                                                   Eigen::Vector2d(nx, ny)))) {
      w_[i] = 0;
      ++counters_.wall_deaths;
    }
    x_[i] = nx;
    y_[i] = ny;
    heading_[i] = th;
    offset_[i] += sw * rng_.FastGaussian();
    alive += w_[i];
  }
  if (!(alive > 0)) {
    ++counters_.recoveries;
    const double hd = st.heading_rad + last_offset;
    Eigen::Vector2d centre = last + st.length_m * Eigen::Vector2d(std::sin(hd), std::cos(hd));
    if (map_->walls.Crosses(last, centre)) centre = last;  // the centre stays this side
    // ... but the draws cross walls, as the MPF's do: a cloud that died
    // everywhere at once may be in the wrong room, and re-seeding it within
    // that room's walls kept it there (docs/positioning.md, 2026-12-25).
    Seed(centre, s_.recovery_sigma_m, last_offset, /*wall_check=*/false);
    return;
  }
  Normalise();
  UpdateEstimate();
}

void Opf::OnFix(const BeaconFix& fix) {
  if (!initialised_) return;
  const double s = std::max(fix.accuracy_m, s_.fix_sigma_floor_m);
  const float k = static_cast<float>(-0.5 / (s * s));
  double sum = 0;
  for (int i = 0; i < s_.particles; ++i) {
    const float dx = x_[i] - static_cast<float>(fix.x_m), dy = y_[i] - static_cast<float>(fix.y_m);
    w_[i] *= std::exp(k * (dx * dx + dy * dy));
    sum += w_[i];
  }
  if (!(sum > 1e-30)) {
    ++counters_.recoveries;
    Seed(Eigen::Vector2d(fix.x_m, fix.y_m), s, estimate_.heading_bias_rad, /*wall_check=*/true);
    return;
  }
  Normalise();
  UpdateEstimate();
}

void Opf::OnModeChange(const ModeChange& mc) {
  if (!initialised_) return;
  const Eigen::Vector2d d = ModeChangeCorrection(mc);
  double alive = 0;
  for (int i = 0; i < s_.particles; ++i) {
    const Eigen::Vector2d from(x_[i], y_[i]), to = from + d;
    if (w_[i] > 0 && map_->walls.Crosses(from, to)) w_[i] = 0;
    x_[i] = static_cast<float>(to.x());
    y_[i] = static_cast<float>(to.y());
    alive += w_[i];
  }
  if (!(alive > 0)) {
    ++counters_.recoveries;
    Seed(estimate_.xy_m + d, s_.recovery_sigma_m, estimate_.heading_bias_rad,
         /*wall_check=*/true);
    return;
  }
  Normalise();
  UpdateEstimate();
}

void Opf::ShiftHeadingBias(double rad) {
  for (float& o : offset_) o -= static_cast<float>(rad);
  estimate_.heading_bias_rad -= rad;
}

template <typename Self, typename Archive>
void Opf::Serialize(Self& self, Archive& a) {
  int32_t n = self.s_.particles;
  a(n);
  if constexpr (Archive::kLoading) {
    if (n != self.s_.particles) {
      a.Fail();
      return;
    }
  }
  for (auto* v : {&self.x_, &self.y_, &self.offset_, &self.heading_, &self.w_})
    a.Raw(v->data(), sizeof(float) * v->size());
  a(self.rng_, self.initialised_, self.counters_.steps, self.counters_.recoveries,
    self.counters_.wall_deaths, self.estimate_);
}

void Opf::SaveState(StateWriter* w) const { Serialize(*this, *w); }

void Opf::LoadState(StateReader* r) {
  Serialize(*this, *r);
  const size_t n = x_.size();
  r->Require(AllWithin(x_.data(), n, -1e6f, 1e6f) && AllWithin(y_.data(), n, -1e6f, 1e6f) &&
             AllWithin(offset_.data(), n, -1e3f, 1e3f) &&
             AllWithin(heading_.data(), n, -1e3f, 1e3f) && AllWithin(w_.data(), n, 0.0f, 1e30f));
}

// ------------------------------------------------------------------- KF --

bool KfSettings::IsValid(std::string* error) const {
  if (!NonNegative({step_length_sigma_m, step_heading_sigma_rad, bias_walk_sigma_rad,
                    init_heading_sigma_rad})) {
    *error = "noise settings must be >= 0";
    return false;
  }
  if (!(fix_sigma_floor_m > 0)) {
    *error = "fix_sigma_floor_m must be > 0";
    return false;
  }
  return true;
}

void Kf::Initialize(const PoseInput& pose) {
  x_ << pose.xy_m.x(), pose.xy_m.y(), 0;
  p_ = Eigen::Vector3d(pose.sigma_m * pose.sigma_m, pose.sigma_m * pose.sigma_m,
                       s_.init_heading_sigma_rad * s_.init_heading_sigma_rad)
           .asDiagonal();
  initialised_ = true;
}

void Kf::OnStep(const StepInput& st) {
  if (!initialised_) return;
  ++counters_.steps;
  const double th = st.heading_rad + x_.z(), l = st.length_m;
  const double s = std::sin(th), c = std::cos(th);
  x_.x() += l * s;
  x_.y() += l * c;
  heading_rad_ = th;
  Eigen::Matrix3d f = Eigen::Matrix3d::Identity();
  f(0, 2) = l * c;
  f(1, 2) = -l * s;
  Eigen::Matrix<double, 3, 2> g = Eigen::Matrix<double, 3, 2>::Zero();
  g << s, l * c, c, -l * s, 0, 0;
  const Eigen::Vector2d q_u(s_.step_length_sigma_m * s_.step_length_sigma_m,
                            s_.step_heading_sigma_rad * s_.step_heading_sigma_rad);
  p_ = f * p_ * f.transpose() + g * q_u.asDiagonal() * g.transpose();
  p_(2, 2) += s_.bias_walk_sigma_rad * s_.bias_walk_sigma_rad;
}

void Kf::OnFix(const BeaconFix& fix) {
  if (!initialised_) return;
  const double sr = std::max(fix.accuracy_m, s_.fix_sigma_floor_m);
  Eigen::Matrix<double, 2, 3> h = Eigen::Matrix<double, 2, 3>::Zero();
  h(0, 0) = h(1, 1) = 1;
  const Eigen::Matrix2d sm = h * p_ * h.transpose() + sr * sr * Eigen::Matrix2d::Identity();
  const Eigen::Matrix<double, 3, 2> k = p_ * h.transpose() * sm.inverse();
  x_ += k * (Eigen::Vector2d(fix.x_m, fix.y_m) - x_.head<2>());
  p_ = (Eigen::Matrix3d::Identity() - k * h) * p_;
}

void Kf::OnModeChange(const ModeChange& mc) {
  if (!initialised_) return;
  x_.head<2>() += ModeChangeCorrection(mc);
}

void Kf::ShiftHeadingBias(double rad) { x_.z() -= rad; }

FilterEstimate Kf::Estimate() const {
  FilterEstimate e;
  e.initialised = initialised_;
  e.xy_m = x_.head<2>();
  e.heading_rad = WrapPi(heading_rad_);
  e.heading_std_rad = std::sqrt(std::max(0.0, p_(2, 2)));
  const double sigma = std::sqrt(std::max(0.0, (p_(0, 0) + p_(1, 1)) / 2));
  e.radius67_m = kR67PerSigma * sigma;
  e.radius95_m = kR95PerSigma * sigma;
  e.heading_bias_rad = x_.z();
  return e;
}

template <typename Self, typename Archive>
void Kf::Serialize(Self& self, Archive& a) {
  a(self.initialised_, self.x_, self.p_, self.heading_rad_, self.counters_.steps);
}

void Kf::SaveState(StateWriter* w) const { Serialize(*this, *w); }

void Kf::LoadState(StateReader* r) {
  Serialize(*this, *r);
  r->Require(AllWithin(x_.data(), 2, -1e6, 1e6) && std::abs(x_.z()) < 1e3 && p_.allFinite() &&
             p_.diagonal().minCoeff() >= 0 && p_.cwiseAbs().maxCoeff() < 1e12 &&
             std::abs(heading_rad_) < 1e3);
}

// ------------------------------------------------------------------ PDR --

void Pdr::Initialize(const PoseInput& pose) {
  xy_m_ = pose.xy_m;
  sigma_m_ = pose.sigma_m;
  initialised_ = true;
}

void Pdr::OnStep(const StepInput& st) {
  if (!initialised_) return;
  ++counters_.steps;
  heading_rad_ = st.heading_rad + bias_rad_;
  xy_m_ += st.length_m * Eigen::Vector2d(std::sin(heading_rad_), std::cos(heading_rad_));
  // Uncertainty grows with the walked distance (about 5 % of each step).
  sigma_m_ = std::hypot(sigma_m_, 0.05 * st.length_m);
}

void Pdr::OnModeChange(const ModeChange& mc) {
  if (!initialised_) return;
  xy_m_ += ModeChangeCorrection(mc);
}

FilterEstimate Pdr::Estimate() const {
  FilterEstimate e;
  e.initialised = initialised_;
  e.xy_m = xy_m_;
  e.heading_rad = WrapPi(heading_rad_);
  e.radius67_m = kR67PerSigma * sigma_m_;
  e.radius95_m = kR95PerSigma * sigma_m_;
  e.heading_bias_rad = bias_rad_;
  return e;
}

template <typename Self, typename Archive>
void Pdr::Serialize(Self& self, Archive& a) {
  a(self.initialised_, self.xy_m_, self.bias_rad_, self.heading_rad_, self.sigma_m_,
    self.counters_.steps);
}

void Pdr::SaveState(StateWriter* w) const { Serialize(*this, *w); }

void Pdr::LoadState(StateReader* r) {
  Serialize(*this, *r);
  r->Require(AllWithin(xy_m_.data(), 2, -1e6, 1e6) && std::abs(bias_rad_) < 1e3 &&
             std::abs(heading_rad_) < 1e3 && sigma_m_ >= 0 && sigma_m_ < 1e7);
}

}  // namespace headway::filter
