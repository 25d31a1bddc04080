#include "core/filter/mpf.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "core/geometry.h"
#include "core/rank_select.h"

namespace headway::filter {
namespace {

// Caps on the recovery count (an int that must not overflow) and on the
// memory setting (a counter saturating one past it).
constexpr int kMaxConsecutiveRecoveries = 64;
constexpr int kMaxRecoveryMemorySteps = 1'000'000;

bool FiniteModel(const StepLengthModel& m) {
  return std::isfinite(m.alpha_m_per_hz) && std::isfinite(m.beta_m_per_var) &&
         std::isfinite(m.gamma_m);
}

// Scratch per thread: a filter's calls run on one thread at a time, and a
// session need not hold it between steps. Each use has its own slot, since
// a step's sines and cosines (kTrig, Mpf::hs_) outlive the cumulative
// weights and squared distances (kCall) taken within the same step.
enum ScratchSlot { kCall, kTrig };
template <ScratchSlot>
float* Scratch(size_t n) {
  thread_local std::vector<float> v;
  if (v.size() < n) v.resize(n);
  return v.data();
}

}  // namespace

namespace {

// Circular mean and spread of weighted angles.
void CircularStats(double s, double c, double w, double* mean, double* std) {
  *mean = std::atan2(s, c);
  const double r = w > 0 ? std::min(1.0, std::hypot(s, c) / w) : 0.0;
  *std = r > 1e-9 ? std::sqrt(-2.0 * std::log(r)) : kPi;
}

}  // namespace

bool MpfSettings::IsValid(std::string* error) const {
  auto fail = [&](const char* m) {
    *error = m;
    return false;
  };
  if (max_particles < 1 || max_particles > 100000)
    return fail("max_particles must be in [1, 100000]");
  if (variable_count && (min_particles < 1 || min_particles > max_particles))
    return fail("min_particles must be in [1, max_particles]");
  if (full_count_walls < 1) return fail("full_count_walls must be >= 1");
  for (double v : {init_heading_sigma_rad, param_spread, gamma_spread_m, step_heading_sigma_rad,
                   turn_heading_sigma_rad, bias_walk_sigma_rad, step_length_sigma_m, param_walk}) {
    if (!(v >= 0) || !std::isfinite(v)) return fail("noise and spread settings must be >= 0");
  }
  if (max_lifetime < 1 || max_lifetime > 65535) return fail("max_lifetime must be in [1, 65535]");
  if (!(c3_m >= 0 && c4 >= 0 && r_min_m > 0 && wall_count_radius_m > 0))
    return fail("divergence radius: c3_m, c4 >= 0 and r_min_m, wall_count_radius_m > 0");
  if (!(fix_sigma_floor_m > 0)) return fail("fix_sigma_floor_m must be > 0");
  if (!(outlier_fix_fraction > 0 && outlier_fix_fraction <= 1) || fixes_to_relocalise < 1)
    return fail("outlier_fix_fraction must be in (0, 1] and fixes_to_relocalise >= 1");
  if (!(min_factor >= 0 && min_factor < 1)) return fail("min_factor must be in [0, 1)");
  if (!(factor_relax >= 0 && factor_relax <= 1)) return fail("factor_relax must be in [0, 1]");
  if (!(label_min_share >= 0 && label_min_share < 0.5))
    return fail("label_min_share must be in [0, 0.5)");
  if (label_resolve_steps < 1) return fail("label_resolve_steps must be >= 1");
  if (!(p_motion_cap > 0 && p_motion_cap <= 1)) return fail("p_motion_cap must be in (0, 1]");
  if (!(trap_survivor_fraction >= 0 && trap_survivor_fraction < 1))
    return fail("trap_survivor_fraction must be in [0, 1)");
  static_assert(kMaxRecoveryMemorySteps == 1'000'000, "the message below names it");
  if (recovery_memory_steps < 0 || recovery_memory_steps > kMaxRecoveryMemorySteps)
    return fail("recovery_memory_steps must be in [0, 1000000]");
  if (!(recovery_sigma_m > 0 && recovery_growth >= 1 && recovery_max_sigma_m >= recovery_sigma_m))
    return fail("recovery: sigma > 0, growth >= 1, max_sigma >= sigma");
  return true;
}

Mpf::Mpf(const MapContext* map, const MpfSettings& settings, const StepLengthModel& step_model)
    : map_(map), s_(settings), model_(step_model), rng_(settings.seed), learnt_(step_model) {
  const size_t n = static_cast<size_t>(s_.max_particles);
  for (auto* v : {&x_, &y_, &bias_, &alpha_, &beta_, &gamma_, &factor_, &heading_}) v->resize(n);
  life_.resize(n);
  label_.resize(n);
  dead_.resize(n);
  p_record_.fill(0.5);  // paper: recognition probabilities start at 0.5
}

void Mpf::Move(int from, int to) {
  x_[to] = x_[from];
  y_[to] = y_[from];
  bias_[to] = bias_[from];
  alpha_[to] = alpha_[from];
  beta_[to] = beta_[from];
  gamma_[to] = gamma_[from];
  factor_[to] = factor_[from];
  heading_[to] = heading_[from];
  if (hs_ != nullptr) {
    hs_[to] = hs_[from];
    hc_[to] = hc_[from];
  }
  life_[to] = life_[from];
  label_[to] = label_[from];
}

void Mpf::Seed(const Eigen::Vector2d& centre_in, double sigma_m, double heading_sigma_rad,
               const StepLengthModel& params, bool wall_check) {
  // A centre off the free area (a fix in a wall, a mean between two
  // corridors) moves to the nearest free point.
  const Eigen::Vector2d centre = map_->NearestFree(centre_in, 20.0).value_or(centre_in);
  const int n = TargetCount();
  for (int i = 0; i < n; ++i) {
    // Fig. 19: a particle must be reachable from the centre without
    // crossing a wall; redraw a few times, else put it at the centre.
    Eigen::Vector2d p = centre;
    for (int attempt = 0; attempt < 8; ++attempt) {
      const Eigen::Vector2d q =
          centre + sigma_m * Eigen::Vector2d(rng_.Gaussian(), rng_.Gaussian());
      if (map_->IsFree(static_cast<float>(q.x()), static_cast<float>(q.y())) &&
          (!wall_check || !map_->walls.Crosses(centre, q))) {
        p = q;
        break;
      }
    }
    x_[i] = static_cast<float>(p.x());
    y_[i] = static_cast<float>(p.y());
    bias_[i] = static_cast<float>(heading_sigma_rad * rng_.Gaussian());
    alpha_[i] = static_cast<float>(params.alpha_m_per_hz * (1 + s_.param_spread * rng_.Gaussian()));
    beta_[i] = static_cast<float>(params.beta_m_per_var * (1 + s_.param_spread * rng_.Gaussian()));
    gamma_[i] = static_cast<float>(params.gamma_m + s_.gamma_spread_m * rng_.Gaussian());
    factor_[i] = 1;
    heading_[i] = 0;
    if (hs_ != nullptr) {
      hs_[i] = 0;
      hc_[i] = 1;
    }
    life_[i] = 1;
    label_[i] = static_cast<uint8_t>(mode_);
  }
  n_ = n;
  split_open_ = false;
  initialised_ = true;
  UpdateEstimate();
}

void Mpf::Initialize(const PoseInput& pose) {
  // A start is as suspect as a recovery: a trap soon after it re-seeds at
  // recovery_growth x recovery_sigma_m.
  consecutive_recoveries_ = 0;
  steps_since_recovery_ = 0;
  const StepLengthModel params = LearntStepModel().value_or(model_);
  Seed(pose.xy_m, pose.sigma_m, s_.init_heading_sigma_rad, params, /*wall_check=*/true);
}

int Mpf::TargetCount() const {
  if (!s_.variable_count || !initialised_) return s_.max_particles;
  const int walls = map_->walls.CountNear(estimate_.xy_m, s_.wall_count_radius_m);
  const double f = std::min(1.0, static_cast<double>(walls) / s_.full_count_walls);
  return s_.min_particles +
         static_cast<int>(std::lround(f * (s_.max_particles - s_.min_particles)));
}

void Mpf::KillDead() {
  // A dead particle's slot takes the last one (the order of the particles
  // means nothing): one move per death, not a shift of all that follow.
  int n = n_;
  for (int i = 0; i < n;) {
    if (!dead_[i]) {
      ++i;
      continue;
    }
    if (i < --n) {
      Move(n, i);
      dead_[i] = dead_[n];  // the moved one is looked at again
    }
  }
  n_ = n;
  ClearDead();
}

void Mpf::Refill(int target) {
  const int live = n_;
  if (live == 0) return;
  if (target < live) {
    // Variable count shrinking: drop the surplus from the end (the order
    // is arbitrary but deterministic).
    n_ = target;
    return;
  }
  if (target == live) return;
  float* cumulative = Scratch<kCall>(static_cast<size_t>(live));
  double total = 0;
  for (int i = 0; i < live; ++i) {
    total += Weight(i);
    cumulative[i] = static_cast<float>(total);
  }
  // Systematic resampling: one uniform offset, then copies at equal steps
  // through the cumulative weights. A single pass, and a particle's number
  // of copies is within one of its expected share.
  const double spacing = total / (target - live);
  double u = rng_.Uniform() * spacing;
  int src = 0;
  for (int k = live; k < target; ++k, u += spacing) {
    while (src < live - 1 && cumulative[src] <= u) ++src;
    Move(src, k);
    life_[k] = 1;  // a copy starts its own life
  }
  n_ = target;
}

Eigen::Vector2d Mpf::WeightedMean() const {
  double w = 0, sx = 0, sy = 0;
  for (int i = 0; i < n_; ++i) {
    const double wi = Weight(i);
    w += wi;
    sx += wi * x_[i];
    sy += wi * y_[i];
  }
  return Eigen::Vector2d(sx / w, sy / w);
}

void Mpf::UpdateEstimate(bool radii) {
  FilterEstimate& e = estimate_;
  e.initialised = initialised_;
  e.particles = n_;
  radii_stale_ = false;
  if (n_ == 0) return;
  double w = 0, sx = 0, sy = 0, hs = 0, hc = 0, b = 0;
  const auto add = [&](int i, double wi) {
    w += wi;
    sx += wi * x_[i];
    sy += wi * y_[i];
    hs += wi * (hs_ != nullptr ? hs_[i] : std::sin(heading_[i]));
    hc += wi * (hc_ != nullptr ? hc_[i] : std::cos(heading_[i]));
    b += wi * bias_[i];
  };
  // One pass over every particle: the estimate's sums and the eq. (10)
  // means (learnt_, what LearntStepModel() gives).
  double alpha = 0, beta = 0, gamma = 0;
  for (int i = 0; i < n_; ++i) {
    const double wi = Weight(i);
    add(i, wi);
    alpha += wi * alpha_[i];
    beta += wi * beta_[i];
    gamma += wi * gamma_[i];
  }
  const double w_all = w;
  // Without a split every particle carries the filter's mode. While a
  // motion-label split is open the cloud is two hypotheses: report the
  // stronger one rather than a mean between them.
  e.mode_label = mode_;
  if (split_open_) {
    double label_w[kChangedLabel + 1] = {0, 0, 0, 0, 0, 0};
    for (int i = 0; i < n_; ++i) label_w[label_[i] <= kChangedLabel ? label_[i] : 0] += Weight(i);
    const int dominant =
        static_cast<int>(std::max_element(label_w, label_w + kChangedLabel + 1) - label_w);
    e.mode_label = dominant == kChangedLabel ? split_to_ : static_cast<CarryingMode>(dominant);
    w = sx = sy = hs = hc = b = 0;
    for (int i = 0; i < n_; ++i) {
      if (label_[i] == dominant) add(i, Weight(i));
    }
  }
  e.xy_m = Eigen::Vector2d(sx / w, sy / w);
  CircularStats(hs, hc, w, &e.heading_rad, &e.heading_std_rad);
  e.heading_bias_rad = b / w;  // eq. (12)
  if (initialised_) {
    learnt_ = model_;
    learnt_.alpha_m_per_hz = alpha / w_all;
    learnt_.beta_m_per_var = beta / w_all;
    learnt_.gamma_m = gamma / w_all;
  }
  if (radii) {
    ComputeRadii();
  } else {
    radii_stale_ = true;
  }
}

void Mpf::ComputeRadii() const {
  radii_stale_ = false;
  if (n_ == 0) return;
  FilterEstimate& e = estimate_;
  const float cx = static_cast<float>(e.xy_m.x()), cy = static_cast<float>(e.xy_m.y());
  // Squared distances: the root is monotonic, so it is taken of the two
  // quantiles only.
  float* d2 = Scratch<kCall>(static_cast<size_t>(n_));
  for (int i = 0; i < n_; ++i) {
    const float dx = x_[i] - cx, dy = y_[i] - cy;
    d2[i] = dx * dx + dy * dy;
  }
  const auto rank = [&](double q) { return std::min(n_ - 1, static_cast<int>(q * n_)); };
  float d67 = 0, d95 = 0;
  SelectTwoRanks(d2, n_, rank(0.67), rank(0.95), &d67, &d95);
  e.radius67_m = std::sqrt(d67);
  e.radius95_m = std::sqrt(d95);
}

void Mpf::OnStep(const StepInput& st) {
  if (!initialised_) return;
  ++counters_.steps;
  const size_t capacity = static_cast<size_t>(s_.max_particles);
  float* trig = Scratch<kTrig>(2 * capacity);
  hs_ = trig;
  hc_ = trig + capacity;
  struct EndOfStep {
    Mpf* mpf;
    ~EndOfStep() { mpf->hs_ = mpf->hc_ = nullptr; }
  } end_of_step{this};
  const float f = static_cast<float>(st.frequency_hz > 0 ? st.frequency_hz : 1.8);
  const float var = static_cast<float>(st.accel_variance);
  const float h0 = static_cast<float>(st.heading_rad);
  const float lo = static_cast<float>(model_.min_m), hi = static_cast<float>(model_.max_m);
  const float max_len = static_cast<float>(std::min<double>(st.max_length_m, model_.max_m));
  const float sh =
      static_cast<float>(st.turning ? s_.turn_heading_sigma_rad : s_.step_heading_sigma_rad);
  const float sl = static_cast<float>(s_.step_length_sigma_m);
  const float sb = static_cast<float>(s_.bias_walk_sigma_rad);
  const float sp = static_cast<float>(s_.param_walk);
  const float relax = static_cast<float>(s_.factor_relax);
  const Eigen::Vector2d last = estimate_.xy_m;
  const double last_bias = estimate_.heading_bias_rad;
  int wall_deaths = 0;
  // In blocks: the random draws first (one sequential generator), then
  // passes over the arrays. The heading and the parameter updates
  // vectorise; the gathers (path constraint, occupancy, walls) and the pass
  // calling libm's sin and cos stay scalar. The arithmetic is the
  // per-particle loop's, so estimates are bit-exact.
  constexpr int kBlock = 64;
  float n_heading[kBlock], n_length[kBlock], n_bias[kBlock], n_param[kBlock];
  float th[kBlock], nx[kBlock], ny[kBlock];
  for (int i0 = 0; i0 < n_; i0 += kBlock) {
    const int m = std::min(kBlock, n_ - i0);
    for (int k = 0; k < m; ++k) {  // a particle's four noises in a row
      rng_.FastGaussianPair(&n_heading[k], &n_length[k]);
      rng_.FastGaussianPair(&n_bias[k], &n_param[k]);
    }
    float* __restrict x = x_.data() + i0;
    float* __restrict y = y_.data() + i0;
    float* __restrict bias = bias_.data() + i0;
    float* __restrict alpha = alpha_.data() + i0;
    float* __restrict beta = beta_.data() + i0;
    float* __restrict gamma = gamma_.data() + i0;
    float* __restrict hs = hs_ + i0;
    float* __restrict hc = hc_ + i0;
    // Eq. (7) with the particle's own heading bias and eq. (10) parameters.
    for (int k = 0; k < m; ++k) th[k] = h0 + bias[k] + sh * n_heading[k];
    if (s_.path_constraint) {
      for (int k = 0; k < m; ++k) th[k] = map_->paths.Apply(x[k], y[k], th[k]);
    }
    for (int k = 0; k < m; ++k) {
      hs[k] = std::sin(th[k]);
      hc[k] = std::cos(th[k]);
      const float len =
          std::min(std::min(std::max(alpha[k] * f + beta[k] * var + gamma[k], lo), hi), max_len) +
          sl * n_length[k];
      nx[k] = x[k] + len * hs[k];
      ny[k] = y[k] + len * hc[k];
    }
    for (int k = 0; k < m; ++k) {
      const bool hit =
          !map_->IsFree(nx[k], ny[k]) ||
          map_->walls.Crosses(Eigen::Vector2d(x[k], y[k]), Eigen::Vector2d(nx[k], ny[k]));
      dead_[i0 + k] = hit;
      wall_deaths += hit;
    }
    for (int k = 0; k < m; ++k) {
      x[k] = nx[k];
      y[k] = ny[k];
      heading_[i0 + k] = th[k];
      bias[k] += sb * n_bias[k];
      const float scale = 1 + sp * n_param[k];
      alpha[k] *= scale;
      beta[k] *= scale;
      gamma[k] *= scale;
      factor_[i0 + k] = 1 - (1 - factor_[i0 + k]) * relax;
    }
  }
  counters_.wall_deaths += wall_deaths;
  KillDead();
  if (n_ > 0 && s_.divergence_radius) {
    const Eigen::Vector2d centre = WeightedMean();
    // Eq. (13), with N_wall counted once around the particles' centre.
    const int n_wall = map_->walls.CountNear(centre, s_.wall_count_radius_m);
    const float r_max = static_cast<float>(s_.c3_m * std::exp(-s_.c4 * n_wall) + s_.r_min_m);
    const float cx = static_cast<float>(centre.x());
    const float cy = static_cast<float>(centre.y());
    int far = 0;
    for (int i = 0; i < n_; ++i) {
      const float dx = x_[i] - cx, dy = y_[i] - cy;
      dead_[i] = dx * dx + dy * dy > r_max * r_max;
      far += dead_[i];
    }
    // Never let the radius alone empty the set.
    if (far < n_) {
      counters_.radius_deaths += far;
      KillDead();
    } else {
      ClearDead();
    }
  }
  if (steps_since_recovery_ <= s_.recovery_memory_steps) ++steps_since_recovery_;  // saturates
  if (n_ < s_.trap_survivor_fraction * s_.max_particles) {
    // (Nearly) every particle hit a wall: the map, the heading or the
    // position is wrong here. Re-seed around where the estimate would have
    // gone, wider when recoveries follow each other, across walls (the
    // estimate may sit in the wrong room).
    ++counters_.recoveries;
    // The count is capped (an int must not overflow in a session that stays
    // trapped); with the default growth sigma is at its cap after three.
    consecutive_recoveries_ = steps_since_recovery_ <= s_.recovery_memory_steps
                                  ? std::min(consecutive_recoveries_ + 1, kMaxConsecutiveRecoveries)
                                  : 0;
    steps_since_recovery_ = 0;
    const double sigma =
        std::min(s_.recovery_max_sigma_m,
                 s_.recovery_sigma_m * std::pow(s_.recovery_growth, consecutive_recoveries_));
    const double hd = st.heading_rad + last_bias;
    Eigen::Vector2d centre = last + st.length_m * Eigen::Vector2d(std::sin(hd), std::cos(hd));
    if (map_->walls.Crosses(last, centre)) centre = last;
    // Biases restart around the compass: a lost cloud's learnt bias is
    // suspect.
    Seed(centre, sigma, s_.recovery_heading_sigma_rad, learnt_, /*wall_check=*/false);
    for (int i = 0; i < n_; ++i) {
      heading_[i] = static_cast<float>(hd);
      hs_[i] = std::sin(heading_[i]);
      hc_[i] = std::cos(heading_[i]);
    }
    UpdateEstimate();
    return;
  }
  if (split_open_) {
    ++split_steps_;
    CheckLabelShares();
  }
  const uint16_t cap = static_cast<uint16_t>(s_.max_lifetime);
  for (int i = 0; i < n_; ++i) life_[i] = std::min<uint16_t>(cap, life_[i] + 1);
  Refill(TargetCount());
  UpdateEstimate();
}

double Mpf::SplitShare() const {
  double w = 0, w_to = 0;
  for (int i = 0; i < n_; ++i) {
    const double wi = Weight(i);
    w += wi;
    if (label_[i] == split_label_) w_to += wi;
  }
  return w > 0 ? w_to / w : 0;
}

void Mpf::CheckLabelShares() {
  const double share = SplitShare();
  if (share < s_.label_min_share) {
    EndSplit(false, CarryingMode::kUnknown, share);
  } else if (1 - share < s_.label_min_share) {
    EndSplit(true, split_to_, share);
  } else if (split_steps_ >= s_.label_resolve_steps) {
    // Time-out. A heading jump that no recognised mode change explained was
    // a turn; a recognised change keeps the stronger hypothesis.
    const bool keep = split_to_ != CarryingMode::kUnknown && share >= 0.5;
    EndSplit(keep, split_to_, share);
  }
}

bool Mpf::ConfirmModeChange(CarryingMode to) {
  if (!split_open_) return false;
  EndSplit(true, to, SplitShare());
  return true;
}

void Mpf::EndSplit(bool keep_changed, CarryingMode to, double share) {
  if (to != CarryingMode::kUnknown) {
    // Eq. (15): p_record = 0.5 p' + 0.5 p_record, p' capped.
    double& p = p_record_[static_cast<int>(to)];
    p = 0.5 * std::min(s_.p_motion_cap, share) + 0.5 * p;
  }
  split_open_ = false;
  int killed = 0;
  for (int i = 0; i < n_; ++i) {
    const bool changed = label_[i] == split_label_;
    dead_[i] = keep_changed ? !changed : changed;
    killed += dead_[i];
  }
  if (killed == n_) {  // nothing would be left: keep everyone
    ClearDead();
    killed = 0;
  }
  counters_.weight_deaths += killed;
  KillDead();
  if (keep_changed) {
    // The changed set's biases carry -offset: hand it to the pipeline,
    // which compensates later headings itself.
    mode_ = to;
    const float off = static_cast<float>(split_offset_rad_);
    for (int i = 0; i < n_; ++i) bias_[i] += off;
    accepted_offset_rad_ = split_offset_rad_;
  }
  for (int i = 0; i < n_; ++i) label_[i] = static_cast<uint8_t>(mode_);
  Refill(TargetCount());
  UpdateEstimate();
}

void Mpf::OnModeChange(const ModeChange& mc) {
  if (!initialised_ || n_ == 0) {
    mode_ = mc.to;
    return;
  }
  if (split_open_) EndSplit(SplitShare() >= 0.5, split_to_, SplitShare());  // settle it first
  const Eigen::Vector2d d = ModeChangeCorrection(mc);
  const double p_motion = s_.motion_labels ? std::clamp(mc.p_motion, 0.0, 1.0) : 1.0;
  int changed = 0;
  for (int i = 0; i < n_; ++i) {
    dead_[i] = 0;
    if (p_motion < 1 && rng_.Uniform() >= p_motion) continue;  // stays in set B
    ++changed;
    label_[i] = p_motion < 1 ? kChangedLabel : static_cast<uint8_t>(mc.to);
    if (p_motion < 1) bias_[i] -= static_cast<float>(mc.offset_rad);
    const Eigen::Vector2d from(x_[i], y_[i]);
    const Eigen::Vector2d to = from + d;
    // The particle really walked the corrected steps, not this straight
    // line, so only its destination is checked.
    if (!map_->IsFree(static_cast<float>(to.x()), static_cast<float>(to.y()))) {
      dead_[i] = 1;
      continue;
    }
    x_[i] = static_cast<float>(to.x());
    y_[i] = static_cast<float>(to.y());
    heading_[i] -= static_cast<float>(mc.offset_rad);  // the last step's, corrected
  }
  ++counters_.mode_splits;
  int died = 0;
  for (int i = 0; i < n_; ++i) died += dead_[i];
  if (died < n_) {
    counters_.wall_deaths += died;
    KillDead();
  } else {
    ClearDead();  // nothing would be left: keep every particle where it was
  }
  if (p_motion >= 1 || changed == 0) {
    mode_ = changed ? mc.to : mode_;
  } else {
    split_open_ = true;
    split_to_ = mc.to;
    split_label_ = kChangedLabel;
    split_offset_rad_ = mc.offset_rad;
    split_steps_ = 0;
  }
  Refill(TargetCount());
  UpdateEstimate();
}

void Mpf::OnFix(const BeaconFix& fix) {
  if (!initialised_) return;
  const double s = std::max(fix.accuracy_m, s_.fix_sigma_floor_m);
  const float k = static_cast<float>(-0.5 / (s * s));
  const float fx = static_cast<float>(fix.x_m), fy = static_cast<float>(fix.y_m);
  const float min_factor = static_cast<float>(s_.min_factor);
  // Each particle's factor, kept aside until the fix is known to be no
  // outlier.
  float* c = Scratch<kCall>(static_cast<size_t>(n_));
  int low = 0;
  for (int i = 0; i < n_; ++i) {
    const float dx = x_[i] - fx, dy = y_[i] - fy;
    c[i] = std::exp(k * (dx * dx + dy * dy));
    low += c[i] < min_factor;
  }
  if (low > s_.outlier_fix_fraction * n_) {
    // The fix disagrees with (nearly) every particle: an outlier, unless
    // the next fixes say the same; then the filter is the one that is lost.
    ++counters_.fixes_rejected;
    if (++disagreeing_fixes_ < s_.fixes_to_relocalise) return;
    disagreeing_fixes_ = 0;
    ++counters_.recoveries;
    // A new start, at the fixes: the widening of traps before it restarts.
    consecutive_recoveries_ = 0;
    steps_since_recovery_ = 0;
    Seed(Eigen::Vector2d(fix.x_m, fix.y_m), s, s_.recovery_heading_sigma_rad, learnt_,
         /*wall_check=*/true);
    return;
  }
  disagreeing_fixes_ = 0;
  for (int i = 0; i < n_; ++i) {
    factor_[i] = c[i];
    dead_[i] = c[i] < min_factor;
  }
  counters_.weight_deaths += low;
  KillDead();
  Refill(TargetCount());
  UpdateEstimate(/*radii=*/false);
}

void Mpf::ShiftHeadingBias(double rad) {
  const float r = static_cast<float>(rad);
  for (int i = 0; i < n_; ++i) bias_[i] -= r;
  estimate_.heading_bias_rad -= rad;
}

std::optional<StepLengthModel> Mpf::LearntStepModel() const {
  // Every change to the particles ends in UpdateEstimate(), which keeps
  // learnt_ (and snapshots carry it).
  if (!initialised_ || n_ == 0) return std::nullopt;
  return learnt_;
}

template <typename Self, typename Archive>
void Mpf::Serialize(Self& self, Archive& a) {
  int32_t cap = self.s_.max_particles, n = self.n_;
  a(cap, n);
  if constexpr (Archive::kLoading) {
    if (cap != self.s_.max_particles || n < 0 || n > cap) {
      a.Fail();  // a snapshot of a filter with another particle budget
      return;
    }
    self.n_ = n;
  }
  for (auto* v : {&self.x_, &self.y_, &self.bias_, &self.alpha_, &self.beta_, &self.gamma_,
                  &self.factor_, &self.heading_})
    a.Raw(v->data(), sizeof(float) * n);
  a.Raw(self.life_.data(), sizeof(uint16_t) * n);
  a.Raw(self.label_.data(), n);
  a(self.model_, self.rng_, self.initialised_, self.mode_, self.p_record_, self.split_open_,
    self.split_to_, self.split_label_, self.split_offset_rad_, self.accepted_offset_rad_);
  a.template As<int32_t>(self.split_steps_);
  a.template As<int32_t>(self.consecutive_recoveries_);
  a.template As<int32_t>(self.steps_since_recovery_);
  a.template As<int32_t>(self.disagreeing_fixes_);
  auto& c = self.counters_;
  a(c.fixes_rejected, self.learnt_, c.steps, c.recoveries, c.wall_deaths, c.radius_deaths,
    c.weight_deaths, c.mode_splits, self.estimate_);
}

void Mpf::SaveState(StateWriter* w) const {
  FreshenRadii();
  Serialize(*this, *w);
}

void Mpf::LoadState(StateReader* r) {
  Serialize(*this, *r);
  if (r->failed()) return;
  radii_stale_ = false;  // a saved estimate has its radii
  // Values a running filter cannot hold are damage: refused, not run.
  const size_t n_ok = static_cast<size_t>(n_);
  constexpr float kMaxCoordM = 1e6f, kMaxAngleRad = 1e3f, kMaxParam = 1e3f;
  r->Require(AllWithin(x_.data(), n_ok, -kMaxCoordM, kMaxCoordM) &&
             AllWithin(y_.data(), n_ok, -kMaxCoordM, kMaxCoordM) &&
             AllWithin(bias_.data(), n_ok, -kMaxAngleRad, kMaxAngleRad) &&
             AllWithin(heading_.data(), n_ok, -kMaxAngleRad, kMaxAngleRad) &&
             AllWithin(alpha_.data(), n_ok, -kMaxParam, kMaxParam) &&
             AllWithin(beta_.data(), n_ok, -kMaxParam, kMaxParam) &&
             AllWithin(gamma_.data(), n_ok, -kMaxParam, kMaxParam) &&
             AllWithin(factor_.data(), n_ok, 0.0f, 1.0f) &&
             AllWithin(label_.data(), n_ok, uint8_t{0}, kChangedLabel) &&
             AllWithin(p_record_.data(), p_record_.size(), 0.0, 1.0) &&
             static_cast<int>(mode_) >= 0 && static_cast<int>(mode_) < kNumCarryingModes &&
             static_cast<int>(split_to_) >= 0 && static_cast<int>(split_to_) < kNumCarryingModes &&
             split_label_ <= kChangedLabel && std::abs(split_offset_rad_) < kMaxAngleRad &&
             std::abs(accepted_offset_rad_.value_or(0)) < kMaxAngleRad && FiniteModel(model_) &&
             FiniteModel(learnt_) && consecutive_recoveries_ >= 0 && steps_since_recovery_ >= 0);
  // Older builds did not cap the count; with the default sigmas, sigma is
  // at recovery_max_sigma_m past the cap for any growth >= 1.04.
  consecutive_recoveries_ = std::min(consecutive_recoveries_, kMaxConsecutiveRecoveries);
  std::fill(dead_.begin(), dead_.end(), 0);
}

}  // namespace headway::filter
