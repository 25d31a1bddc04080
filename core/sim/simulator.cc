#include "core/sim/simulator.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "core/geometry.h"

namespace headway::sim {
namespace {

using Eigen::AngleAxisd;
using Eigen::Matrix3d;
using Eigen::Quaterniond;
using Eigen::Vector2d;
using Eigen::Vector3d;

constexpr int64_t kGridNs = 500'000;  // internal time step, 0.5 ms
constexpr double kGridS = kGridNs * 1e-9;
constexpr double kTrunkHeightM = 1.0;
constexpr double kCadenceLagS = 0.25;  // the cadence's time constant, s
// Vertical bounce acceleration amplitude per (step length * freq^2), chosen so
// that a 0.75 m step at 1.8 Hz gives ~3 m/s^2, |a| std ~2 m/s^2, as in the
// Oxford hand-held traces (see docs/simulator.md).
constexpr double kBounceGain = 1.3;

double SmootherStep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * x * (x * (x * 6 - 15) + 10);
}

Quaterniond Rx(double a) { return Quaterniond(AngleAxisd(a, Vector3d::UnitX())); }
Quaterniond Ry(double a) { return Quaterniond(AngleAxisd(a, Vector3d::UnitY())); }
Quaterniond Rz(double a) { return Quaterniond(AngleAxisd(a, Vector3d::UnitZ())); }

// Phone pose relative to the body frame B (x right, y forward, z up; origin
// at the trunk point) for one carrying mode at gait phase `phi` (rad, 2*pi
// per step, 4*pi per stride) with gait envelope `amp` in [0, 1].
struct ModePose {
  Vector3d offset_m;
  Quaterniond device_to_body;
};

// The phone moving from one carrying pose to the next, fraction w of the
// way: one way round for the whole transition, fixed by the two modes'
// neutral poses. Slerp's shortest way flips from one sample to the next
// when the poses are half a turn apart and the gait sways them (seed 7's
// swinging -> pocket turned the phone by 3 rad in 10 ms).
Quaterniond TransitionAttitude(Quaterniond from, Quaterniond to, const Quaterniond& from_neutral,
                               Quaterniond to_neutral, double w) {
  if (from.dot(from_neutral) < 0) from.coeffs() = -from.coeffs();
  if (to_neutral.dot(from_neutral) < 0) to_neutral.coeffs() = -to_neutral.coeffs();
  if (to.dot(to_neutral) < 0) to.coeffs() = -to.coeffs();
  const Quaterniond rel = from.conjugate() * to;  // not folded onto the short way
  const double n = rel.vec().norm();
  if (n < 1e-12) return from;
  const double angle = 2 * std::atan2(n, rel.w());
  return (from * Quaterniond(Eigen::AngleAxisd(w * angle, rel.vec() / n))).normalized();
}

ModePose PoseFor(CarryingMode mode, double phi, double amp, double yaw_offset_rad) {
  ModePose p;
  const Quaterniond yaw = Rz(-yaw_offset_rad);
  switch (mode) {
    case CarryingMode::kCalling: {
      // Device y up, screen (z) towards the head on the left, tilted forward.
      p.offset_m = Vector3d(0.12, 0.05, 0.62);
      p.device_to_body =
          yaw * Rx(-0.35) * Rz(-kPi / 2) * Rx(kPi / 2) * Rx(0.03 * amp * std::sin(phi + 0.7));
      break;
    }
    case CarryingMode::kSwinging: {
      // Arm pendulum at the stride frequency; screen towards the leg.
      const double theta = 0.55 * amp * std::sin(phi / 2);
      const Quaterniond arm = Rx(theta);
      p.offset_m = Vector3d(0.22, 0.0, 0.45) + arm * Vector3d(0, 0, -0.62);
      p.device_to_body = yaw * arm * Ry(-kPi / 2);
      break;
    }
    case CarryingMode::kPocket: {
      // Front trouser pocket: device y down the thigh, screen forward.
      const double theta = 0.45 * amp * std::sin(phi / 2 + kPi);
      const Quaterniond thigh = Rx(theta);
      p.offset_m = Vector3d(0.12, 0.06, -0.05) + thigh * Vector3d(0, 0, -0.2);
      p.device_to_body = yaw * thigh * Rx(-kPi / 2);
      break;
    }
    case CarryingMode::kHandheld:
    case CarryingMode::kUnknown:
    default: {
      // Texting: in front of the chest, top edge forward, pitched up 35 deg,
      // with a small hand bob.
      p.offset_m = Vector3d(0.05, 0.35, 0.25);
      p.device_to_body =
          yaw * Rx(0.61 + 0.05 * amp * std::sin(phi + 1.0)) * Ry(0.035 * amp * std::sin(phi / 2));
      break;
    }
  }
  return p;
}

}  // namespace

bool SimOptions::IsValid(std::string* error) const {
  auto fail = [&](std::string msg) {
    *error = std::move(msg);
    return false;
  };
  if (!(duration_s > 0 && duration_s <= 7 * 24 * 3600.0))
    return fail("duration_s must be in (0, 1 week]");
  if (!(imu_rate_hz >= 10 && imu_rate_hz <= 1000)) return fail("imu_rate_hz must be in [10, 1000]");
  if (!(mag_rate_hz >= 1 && mag_rate_hz <= 1000)) return fail("mag_rate_hz must be in [1, 1000]");
  if (!(truth_rate_hz >= 1 && truth_rate_hz <= 1000))
    return fail("truth_rate_hz must be in [1, 1000]");
  if (!(step_freq_min_hz > 0.5 && step_freq_min_hz <= step_freq_mean_hz &&
        step_freq_mean_hz <= step_freq_max_hz && step_freq_max_hz <= 4.0)) {
    return fail("need 0.5 < step_freq_min_hz <= step_freq_mean_hz <= step_freq_max_hz <= 4");
  }
  if (!(gamma_m + alpha_m_per_hz * step_freq_min_hz > 0.2))
    return fail("step length model gives steps < 0.2 m");
  if (!(walker_param_spread >= 0 && walker_param_spread < 0.5))
    return fail("walker_param_spread must be in [0, 0.5)");
  if (!(mode_transition_s >= 0 && mode_transition_s < 10))
    return fail("mode_transition_s must be in [0, 10)");
  for (size_t i = 0; i < modes.size(); ++i) {
    if (modes[i].mode == CarryingMode::kUnknown)
      return fail("modes: 'unknown' is not a carrying mode");
    if (i > 0 && !(modes[i].start_s >= modes[i - 1].start_s + mode_transition_s)) {
      return fail("modes: start_s must increase by at least mode_transition_s");
    }
  }
  if (!(earth_field_ut > 10 && earth_field_ut < 80))
    return fail("earth_field_ut must be in (10, 80)");
  if (!(disturbance_max_ut >= 0 && disturbance_max_ut < earth_field_ut)) {
    return fail("disturbance_max_ut must be in [0, earth_field_ut)");
  }
  if (!(scan_interval_s >= 0.1)) return fail("scan_interval_s must be >= 0.1");
  if (!(beacon_dropout >= 0 && beacon_dropout < 1)) return fail("beacon_dropout must be in [0, 1)");
  if (!(errors.drop_probability >= 0 && errors.drop_probability < 0.5)) {
    return fail("errors.drop_probability must be in [0, 0.5)");
  }
  if (!(errors.timing_jitter_ms >= 0 && errors.timing_jitter_ms * 4 < 1000.0 / imu_rate_hz)) {
    return fail("errors.timing_jitter_ms must be >= 0 and well below the sample interval");
  }
  if (!(lateral_offset_m >= 0 && lateral_offset_m <= 0.8))
    return fail("lateral_offset_m must be in [0, 0.8]");
  if (!(stop_probability >= 0 && stop_probability <= 1))
    return fail("stop_probability must be in [0, 1]");
  return true;
}

struct Simulator::Impl {
  Impl(const SimOptions& opt, const OfficeLayout& off) : o(opt), office(off), rng(opt.seed) {}

  double Normal(double sigma) { return sigma * std::normal_distribution<double>(0, 1)(rng); }
  double Uniform(double lo, double hi) {
    return std::uniform_real_distribution<double>(lo, hi)(rng);
  }
  Vector3d Normal3(double sigma) { return {Normal(sigma), Normal(sigma), Normal(sigma)}; }

  void Init();
  Vector2d PickNextTarget();
  void StartStep();
  void Advance();
  Vector3d PhonePosition(double t_s, Quaterniond* device_to_world, CarryingMode* label);
  int64_t NextTime(int64_t k, double rate_hz) const {
    return o.start_time_ns + static_cast<int64_t>(std::llround(k * 1e9 / rate_hz));
  }
  void EmitScan(int64_t t_ns, const Vector3d& phone);
  Vector3d FieldAt(const Vector3d& p) const;  // indoor disturbance, uT

  SimOptions o;
  const OfficeLayout& office;
  std::mt19937_64 rng;
  WalkerTruth walker;
  Vector3d earth_ut;
  struct Bump {
    Vector3d centre, field_ut;
    double inv_two_s2;
  };
  std::vector<Bump> bumps;
  double bump_scale = 1.0;

  // Walker state at grid index n.
  int64_t n = 0;
  Vector2d trunk;
  double heading = 0, turn_rate = 0, speed = 0;
  // The cadence follows each step's drawn cadence (freq_target) smoothly: a
  // jump in the phase rate is a jump in a swinging arm's velocity, an
  // impulse of tens of g in the accelerometer.
  double phase = 0, freq = 1.8, freq_target = 1.8, step_len = 0.7, bounce_m = 0,
         bounce_target_m = 0;
  // Gait amplitude (0 standing, 1 walking) and its rate, 1/s: second order,
  // so that starting and stopping move the arm without a velocity jump.
  double amp = 0, amp_rate = 0;
  bool standing = true, stop_at_next_step = false;
  double stand_until_s = 0;
  double dist_since_step = 0;
  // Route: the walker heads for `target`; `after` is the waypoint after it,
  // known in advance so that the walker slows down before sharp turns.
  int prev_node = -1, cur_node = 0;
  size_t lap_pos = 0;
  Vector2d target, after;
  // Modes.
  std::vector<ModeSegment> modes;
  std::vector<double> mode_yaw;  // per segment, rad

  // Phone pose at grid n and position at n - 1, for the second difference.
  Vector3d p_prev, p_cur;
  Quaterniond q_cur;
  CarryingMode label_cur = CarryingMode::kUnknown;
  bool have_prev = false, have_cur = false;
  // Sensor schedules (sample counters).
  int64_t imu_k = 0, mag_k = 0, truth_k = 0, scan_k = 0;
  int64_t next_imu_ns = INT64_MIN, next_mag_ns = INT64_MIN;
  Quaterniond q_last_gyro;
  int64_t t_last_gyro_ns = INT64_MIN;
  // Specific force in the device frame summed over the grid steps since the
  // last accelerometer sample: the sensor reports its interval's mean.
  Vector3d force_sum = Vector3d::Zero();
  int force_n = 0;
  Vector3d gyro_bias;
  bool done = false;
  std::deque<SimEvent> out;
};

void Simulator::Impl::Init() {
  const double s = o.walker_param_spread;
  walker.alpha = o.alpha_m_per_hz * (1 + Normal(s));
  walker.beta = o.beta_m_per_var * (1 + Normal(s));
  walker.gamma = o.gamma_m * (1 + Normal(s));
  Matrix3d soft = Matrix3d::Identity();
  for (int i = 0; i < 3; ++i) {
    for (int j = i; j < 3; ++j) {
      const double v = Uniform(-o.errors.soft_iron, o.errors.soft_iron);
      soft(i, j) += v;
      if (i != j) soft(j, i) += v;
    }
  }
  walker.soft_iron = soft;
  walker.hard_iron_ut = Normal3(o.errors.hard_iron_ut);
  walker.gyro_bias0_radps = Normal3(o.errors.gyro_bias_radps);
  walker.accel_bias_mps2 = Normal3(o.errors.accel_bias_mps2);
  gyro_bias = walker.gyro_bias0_radps;

  const double inc = o.inclination_deg * kPi / 180, dec = o.declination_deg * kPi / 180;
  const double h = o.earth_field_ut * std::cos(inc);
  earth_ut = Vector3d(h * std::sin(dec), h * std::cos(dec), -o.earth_field_ut * std::sin(inc));

  // Indoor disturbance: smooth vector bumps (steel, wiring, furniture), about
  // one per 50 m^2, scaled so that max |d| = disturbance_max_ut on the floor.
  const int nb = std::max(4, static_cast<int>(office.width_m * office.height_m / 50));
  for (int i = 0; i < nb; ++i) {
    const double sigma = Uniform(1.5, 4.0);
    Vector3d dir = Normal3(1.0);
    dir.normalize();
    bumps.push_back(
        {Vector3d(Uniform(0, office.width_m), Uniform(0, office.height_m), Uniform(0, 3)),
         dir * Uniform(0.3, 1.0), 1.0 / (2 * sigma * sigma)});
  }
  double max_d = 0;
  for (double x = 0; x <= office.width_m; x += 1.0) {
    for (double y = 0; y <= office.height_m; y += 1.0) {
      max_d = std::max(max_d, FieldAt(Vector3d(x, y, 1.2)).norm());
    }
  }
  bump_scale = max_d > 0 ? o.disturbance_max_ut / max_d : 0;

  // Modes: default four equal parts.
  modes = o.modes;
  if (modes.empty() && o.duration_s < 8 * o.mode_transition_s + 8) {
    modes.push_back({0, CarryingMode::kHandheld});
  } else if (modes.empty()) {
    const CarryingMode order[] = {CarryingMode::kHandheld, CarryingMode::kCalling,
                                  CarryingMode::kSwinging, CarryingMode::kPocket};
    for (int i = 0; i < 4; ++i) modes.push_back({o.duration_s * i / 4, order[i]});
  }
  for (const ModeSegment& m : modes) {
    const double spread_deg = m.mode == CarryingMode::kPocket     ? 15
                              : m.mode == CarryingMode::kSwinging ? 10
                              : m.mode == CarryingMode::kCalling  ? 3
                                                                  : 5;
    mode_yaw.push_back(Normal(spread_deg) * kPi / 180);
  }

  // Start standing at the first route node, facing the second.
  cur_node = o.random_route ? static_cast<int>(rng() % office.nodes.size()) : office.lap[0];
  trunk = office.nodes[cur_node];
  target = PickNextTarget();
  after = PickNextTarget();
  heading = HeadingOf(target.x() - trunk.x(), target.y() - trunk.y());
  stand_until_s = o.initial_stand_s;
  freq = freq_target = o.step_freq_mean_hz;
  StartStep();
  freq = freq_target;
}

Vector2d Simulator::Impl::PickNextTarget() {
  int next;
  if (o.random_route) {
    std::vector<int> nbrs;
    for (auto [a, b] : office.edges) {
      if (a == cur_node) nbrs.push_back(b);
      if (b == cur_node) nbrs.push_back(a);
    }
    std::vector<int> forward;
    for (int v : nbrs) {
      if (v != prev_node) forward.push_back(v);
    }
    const std::vector<int>& pool = forward.empty() ? nbrs : forward;
    next = pool[rng() % pool.size()];
  } else {
    lap_pos = (lap_pos + 1) % office.lap.size();
    next = office.lap[lap_pos];
  }
  prev_node = cur_node;
  cur_node = next;
  // Lateral offset perpendicular to the incoming edge.
  const Vector2d d = (office.nodes[cur_node] - office.nodes[prev_node]).normalized();
  return office.nodes[cur_node] +
         Vector2d(d.y(), -d.x()) * Uniform(-o.lateral_offset_m, o.lateral_offset_m);
}

void Simulator::Impl::StartStep() {
  // Next step's cadence: bounded, mean-reverting random walk.
  freq_target += Normal(0.04) + 0.1 * (o.step_freq_mean_hz - freq_target);
  freq_target = std::clamp(freq_target, o.step_freq_min_hz, o.step_freq_max_hz);
  const double f = freq_target;
  // Eq. (10) with the bounce variance that the step itself produces; a few
  // fixed-point iterations since var depends on L.
  const double l0 = walker.alpha * f + walker.gamma + Normal(o.step_length_noise_m);
  double len = l0;
  for (int i = 0; i < 4; ++i) {
    const double acc_amp = kBounceGain * len * f * f;
    len = l0 + walker.beta * acc_amp * acc_amp / 2;
  }
  step_len = std::max(0.2, len);
  const double w = 2 * kPi * f;
  bounce_target_m = kBounceGain * step_len * f * f / (w * w);
}

void Simulator::Impl::Advance() {
  const double t = n * kGridS;
  const bool walking = !standing;
  if (standing && t >= stand_until_s) {
    // Walking starts with a heel strike. The gait has died out while
    // standing (amp <= 5e-4 after the shortest, 2 s stand), so the phase
    // restarts with a jump of at most ~0.2 mm: after a stand of 2.0-2.1 s
    // one reading in twenty can show up to ~3.5 g (docs/simulator.md).
    standing = false;
    phase = 0;
  }

  // Steering towards the target with a rate-limited, lagged turn rate.
  Vector2d d = target - trunk;
  if (d.norm() < 0.6) {
    target = after;
    after = PickNextTarget();
    if (Uniform(0, 1) < o.stop_probability) stop_at_next_step = true;
    d = target - trunk;
  }
  const double err = WrapPi(HeadingOf(d.x(), d.y()) - heading);
  const double cmd = std::clamp(3.0 * err, -1.6, 1.6);
  turn_rate += (cmd - turn_rate) * kGridS / 0.15;
  heading = WrapPi(heading + turn_rate * kGridS);

  // Slow down while the heading is off, and ahead of a sharp turn at the
  // target (a U-turn to ~30%, a right angle to ~70% of walking speed).
  const Vector2d leg_in = target - trunk, leg_out = after - target;
  double slow = std::max(0.25, std::cos(std::min(std::abs(err), kPi / 2)));
  if (leg_in.norm() < 2.5 && leg_out.norm() > 1e-6) {
    const double turn =
        std::abs(WrapPi(HeadingOf(leg_out.x(), leg_out.y()) - HeadingOf(leg_in.x(), leg_in.y())));
    slow = std::min(slow, std::max(0.3, std::cos(turn / 2)));
  }
  const double speed_target = walking ? step_len * freq * slow : 0.0;
  speed += (speed_target - speed) * kGridS / 0.6;
  constexpr double kAmpOmega = 5.0;  // rad/s: critically damped, settles in ~1 s
  amp_rate +=
      (kAmpOmega * kAmpOmega * ((walking ? 1.0 : 0.0) - amp) - 2 * kAmpOmega * amp_rate) * kGridS;
  amp += amp_rate * kGridS;
  bounce_m += (bounce_target_m - bounce_m) * kGridS / 0.3;
  const Vector2d step = speed * kGridS * Vector2d(std::sin(heading), std::cos(heading));
  trunk += step;
  dist_since_step += step.norm();

  // phase runs over a stride (two steps, 4*pi) so that the half-frequency
  // terms sin(phase / 2) stay smooth; heel strikes at 0 and 2*pi. It runs
  // on while standing (the arm swings out as amp decays): stopping it would
  // stop a swinging arm dead.
  const double before = phase;
  freq += (freq_target - freq) * kGridS / kCadenceLagS;
  phase += 2 * kPi * freq * kGridS;
  if (phase >= 4 * kPi) phase -= 4 * kPi;
  if (walking) {
    if ((before < 2 * kPi && phase >= 2 * kPi) || phase < before) {  // heel strike
      out.push_back(StepTruth{o.start_time_ns + n * kGridNs, dist_since_step, freq_target});
      dist_since_step = 0;
      StartStep();
      if (stop_at_next_step) {
        stop_at_next_step = false;
        standing = true;
        stand_until_s = t + Uniform(2.0, 5.0);
      }
    }
  }
  ++n;
}

Vector3d Simulator::Impl::PhonePosition(double t_s, Quaterniond* device_to_world,
                                        CarryingMode* label) {
  // Current mode segment and blend with the previous one.
  size_t seg = 0;
  while (seg + 1 < modes.size() && modes[seg + 1].start_s <= t_s) ++seg;
  ModePose pose = PoseFor(modes[seg].mode, phase, amp, mode_yaw[seg]);
  *label = modes[seg].mode;
  if (seg > 0 && o.mode_transition_s > 0 && t_s - modes[seg].start_s < o.mode_transition_s) {
    const double w = SmootherStep((t_s - modes[seg].start_s) / o.mode_transition_s);
    const ModePose from = PoseFor(modes[seg - 1].mode, phase, amp, mode_yaw[seg - 1]);
    pose.offset_m = (1 - w) * from.offset_m + w * pose.offset_m;
    pose.device_to_body =
        TransitionAttitude(from.device_to_body, pose.device_to_body,
                           PoseFor(modes[seg - 1].mode, 0, 0, mode_yaw[seg - 1]).device_to_body,
                           PoseFor(modes[seg].mode, 0, 0, mode_yaw[seg]).device_to_body, w);
    if (w < 0.5) *label = modes[seg - 1].mode;
  }
  const Quaterniond body = HeadingRotation(heading);
  *device_to_world = (body * pose.device_to_body).normalized();
  // Gait oscillations of the trunk (world frame): vertical bounce, lowest at
  // heel strike; forward surge at the step frequency; sway at half of it.
  const Vector3d fwd(std::sin(heading), std::cos(heading), 0);
  const Vector3d right(std::cos(heading), -std::sin(heading), 0);
  const Vector3d osc = Vector3d(0, 0, -amp * bounce_m * std::cos(phase)) +
                       fwd * (0.5 * amp * bounce_m * std::sin(phase)) +
                       right * (0.03 * amp * std::sin(phase / 2));
  return Vector3d(trunk.x(), trunk.y(), kTrunkHeightM) + osc + body * pose.offset_m;
}

Eigen::Vector3d Simulator::Impl::FieldAt(const Eigen::Vector3d& p) const {
  Vector3d d = Vector3d::Zero();
  for (const auto& b : bumps)
    d += b.field_ut * std::exp(-(p - b.centre).squaredNorm() * b.inv_two_s2);
  return d * bump_scale;
}

Eigen::Vector3d Simulator::FieldAt(const Eigen::Vector3d& p) const { return impl_->FieldAt(p); }

void Simulator::Impl::EmitScan(int64_t t_ns, const Vector3d& phone) {
  BeaconScan scan;
  scan.t_ns = t_ns;
  struct Heard {
    double rssi;
    const SimBeacon* b;
  };
  std::vector<Heard> heard;
  for (const SimBeacon& b : office.beacons) {
    const double dist =
        std::max(0.5, (phone - Vector3d(b.xy_m.x(), b.xy_m.y(), b.height_m)).norm());
    const int walls = CountWallCrossings(office, trunk, b.xy_m);
    const double rssi = b.tx_power_dbm - 10 * b.path_loss_exponent * std::log10(dist) -
                        walls * o.wall_loss_db + Normal(o.shadowing_db);
    if (Uniform(0, 1) < o.beacon_dropout || rssi < o.rssi_floor_dbm) continue;
    scan.observations.push_back({t_ns, b.id, BeaconKind::kBle, std::round(rssi), b.tx_power_dbm});
    heard.push_back({rssi, &b});
  }
  if (scan.observations.empty()) return;
  out.push_back(scan);
  if (heard.size() < 3) return;
  // Fix: weighted centroid of the 3 strongest, weights 1/range^2 with the
  // range inverted from the path-loss model.
  std::partial_sort(heard.begin(), heard.begin() + 3, heard.end(),
                    [](const Heard& a, const Heard& b) { return a.rssi > b.rssi; });
  Vector2d sum = Vector2d::Zero();
  double wsum = 0, range_sum = 0;
  for (int i = 0; i < 3; ++i) {
    const SimBeacon& b = *heard[i].b;
    const double range =
        std::pow(10.0, (b.tx_power_dbm - heard[i].rssi) / (10 * b.path_loss_exponent));
    const double w = 1.0 / std::max(0.25, range * range);
    sum += w * b.xy_m;
    wsum += w;
    range_sum += range;
  }
  const Vector2d c = sum / wsum;
  out.push_back(BeaconFix{t_ns, c.x(), c.y(), 0, std::max(1.0, range_sum / 6)});
}

Simulator::Simulator(const SimOptions& options, const OfficeLayout& office)
    : impl_(std::make_unique<Impl>(options, office)) {
  impl_->Init();
}
Simulator::~Simulator() = default;
const WalkerTruth& Simulator::walker() const { return impl_->walker; }

bool Simulator::Next(SimEvent* event) {
  Impl& s = *impl_;
  const SimOptions& o = s.o;
  const int64_t end_ns = o.start_time_ns + SToNs(o.duration_s);
  while (s.out.empty()) {
    if (s.done) return false;
    // State at grid n; we need the position at n - 1, n and n + 1.
    const int64_t t_ns = o.start_time_ns + s.n * kGridNs;
    if (t_ns >= end_ns) {
      s.done = true;
      continue;
    }
    const double t_s = s.n * kGridS;
    if (!s.have_cur) {
      s.p_cur = s.PhonePosition(t_s, &s.q_cur, &s.label_cur);
      s.have_cur = true;
    }
    const Quaterniond q = s.q_cur;
    const CarryingMode label = s.label_cur;
    const Vector3d p_now = s.p_cur;
    const Vector2d trunk_now = s.trunk;
    const double heading_now = s.heading;
    s.Advance();
    const Vector3d p_next = s.PhonePosition(t_s + kGridS, &s.q_cur, &s.label_cur);
    s.p_cur = p_next;
    if (!s.have_prev) {
      s.p_prev = p_now - (p_next - p_now);  // constant velocity before t = 0
      s.have_prev = true;
    }
    const Vector3d accel_world = (p_next - 2 * p_now + s.p_prev) / (kGridS * kGridS);
    s.p_prev = p_now;
    s.force_sum += q.conjugate() * (accel_world + Vector3d(0, 0, o.gravity_mps2));
    ++s.force_n;

    // Sample k of a stream is due at its nominal time plus a jitter drawn once.
    auto schedule = [&](int64_t k, double rate) {
      return s.NextTime(k, rate) + static_cast<int64_t>(s.Normal(o.errors.timing_jitter_ms) * 1e6);
    };
    if (s.next_imu_ns == INT64_MIN) {
      s.next_imu_ns = schedule(0, o.imu_rate_hz);
      s.next_mag_ns = schedule(0, o.mag_rate_hz);
    }
    if (t_ns >= s.next_imu_ns) {
      s.next_imu_ns = std::max(t_ns + 1, schedule(++s.imu_k, o.imu_rate_hz));
      const bool dropped = s.Uniform(0, 1) < o.errors.drop_probability;
      if (!dropped) {
        ImuSample imu;
        imu.t_ns = t_ns;
        imu.accel_mps2 = s.force_sum / s.force_n + s.walker.accel_bias_mps2 +
                         s.Normal3(o.errors.accel_noise_mps2);
        imu.has_accel = true;
        if (s.t_last_gyro_ns != INT64_MIN) {
          const double dt = (t_ns - s.t_last_gyro_ns) * 1e-9;
          s.gyro_bias += s.Normal3(o.errors.gyro_bias_walk_radps_per_sqrt_s * std::sqrt(dt));
          const Eigen::AngleAxisd inc(s.q_last_gyro.conjugate() * q);
          imu.gyro_radps =
              inc.axis() * (inc.angle() / dt) + s.gyro_bias + s.Normal3(o.errors.gyro_noise_radps);
          imu.has_gyro = true;
        }
        s.q_last_gyro = q;
        s.t_last_gyro_ns = t_ns;
        s.out.push_back(imu);
      }
      s.force_sum.setZero();  // a dropped sample's interval is gone with it
      s.force_n = 0;
    }
    if (t_ns >= s.next_mag_ns) {
      s.next_mag_ns = std::max(t_ns + 1, schedule(++s.mag_k, o.mag_rate_hz));
      if (s.Uniform(0, 1) >= o.errors.drop_probability) {
        const Vector3d field = s.earth_ut + s.FieldAt(p_now);
        ImuSample mag;
        mag.t_ns = t_ns;
        mag.mag_ut = s.walker.soft_iron * (q.conjugate() * field) + s.walker.hard_iron_ut +
                     s.Normal3(o.errors.mag_noise_ut);
        mag.has_mag = true;
        s.out.push_back(mag);
      }
    }
    if (t_ns >= s.NextTime(s.truth_k, o.truth_rate_hz)) {
      ++s.truth_k;
      PoseTruth p;
      p.t_ns = t_ns;
      p.position_m = Vector3d(trunk_now.x(), trunk_now.y(), p_now.z());
      p.device_to_map = q;
      p.has_attitude = true;
      p.walking_heading_rad = heading_now;
      p.has_walking_heading = true;
      p.mode = label;
      s.out.push_back(p);
    }
    if ((o.beacons_until_s < 0 || t_s < o.beacons_until_s) &&
        t_ns >= s.NextTime(s.scan_k, 1.0 / o.scan_interval_s)) {
      ++s.scan_k;
      s.EmitScan(t_ns, p_now);
    }
  }
  *event = std::move(s.out.front());
  s.out.pop_front();
  return true;
}

ModeTimeline::ModeTimeline(const SimOptions& options) {
  Simulator sim(options);
  SimEvent e;
  while (sim.Next(&e)) {
    if (const auto* p = std::get_if<PoseTruth>(&e)) {
      if (changes_.empty() || changes_.back().second != p->mode)
        changes_.emplace_back(p->t_ns, p->mode);
    }
  }
}

CarryingMode ModeTimeline::At(int64_t t_ns) const {
  auto it = std::upper_bound(changes_.begin(), changes_.end(), t_ns,
                             [](int64_t t, const auto& c) { return t < c.first; });
  return it == changes_.begin() ? CarryingMode::kUnknown : (it - 1)->second;
}

absl::StatusOr<bool> SimulatorSource::Next(SensorEvent* event) {
  SimEvent e;
  while (sim_.Next(&e)) {
    if (auto* imu = std::get_if<ImuSample>(&e)) {
      *event = *imu;
      return true;
    }
    if (auto* scan = std::get_if<BeaconScan>(&e)) {
      *event = std::move(*scan);
      return true;
    }
    if (auto* fix = std::get_if<BeaconFix>(&e)) {
      *event = *fix;
      return true;
    }
  }
  return false;
}

MagCapture SimulateMagCapture(const MagCaptureOptions& o) {
  std::mt19937_64 rng(o.seed);
  auto normal = [&](double s) { return s * std::normal_distribution<double>(0, 1)(rng); };
  auto uniform = [&](double lo, double hi) {
    return std::uniform_real_distribution<double>(lo, hi)(rng);
  };
  MagCapture cap;
  cap.field_ut = o.field_ut;
  cap.soft_iron = Matrix3d::Identity();
  for (int i = 0; i < 3; ++i) {
    for (int j = i; j < 3; ++j) {
      if (i != j && !o.cross_axis_soft_iron) continue;
      const double v = uniform(-o.errors.soft_iron, o.errors.soft_iron);
      cap.soft_iron(i, j) += v;
      if (i != j) cap.soft_iron(j, i) += v;
    }
  }
  cap.hard_iron_ut = Vector3d(normal(o.errors.hard_iron_ut), normal(o.errors.hard_iron_ut),
                              normal(o.errors.hard_iron_ut));
  if (o.soft_iron) cap.soft_iron = *o.soft_iron;
  if (o.hard_iron_ut) cap.hard_iron_ut = *o.hard_iron_ut;
  const double inc = o.inclination_deg * kPi / 180;
  const Vector3d field(0, o.field_ut * std::cos(inc), -o.field_ut * std::sin(inc));
  const Vector3d gyro_bias(normal(o.errors.gyro_bias_radps), normal(o.errors.gyro_bias_radps),
                           normal(o.errors.gyro_bias_radps));
  // Start lying flat, facing a random heading; rotate about each axis in turn.
  const Quaterniond start = Rz(uniform(-kPi, kPi));
  const int n = static_cast<int>(o.rotation_s * o.rate_hz);
  const double rate = 2 * kPi / o.rotation_s;
  Quaterniond q = start;
  for (int phase = 0; phase < 2; ++phase) {
    const int axis = phase == 0 ? o.first_axis : o.second_axis;
    Vector3d w = Vector3d::Zero();
    w[axis] = rate;
    for (int k = 0; k < n; ++k) {
      ImuSample s;
      s.t_ns = SToNs((phase * n + k) / o.rate_hz);
      s.accel_mps2 = q.conjugate() * Vector3d(0, 0, 9.81) +
                     Vector3d(normal(o.errors.accel_noise_mps2), normal(o.errors.accel_noise_mps2),
                              normal(o.errors.accel_noise_mps2));
      s.gyro_radps = w + gyro_bias;
      s.mag_ut = cap.soft_iron * (q.conjugate() * field) + cap.hard_iron_ut +
                 Vector3d(normal(o.errors.mag_noise_ut), normal(o.errors.mag_noise_ut),
                          normal(o.errors.mag_noise_ut));
      s.has_accel = s.has_gyro = s.has_mag = true;
      cap.samples.push_back(s);
      q = (q * Quaterniond(AngleAxisd(rate / o.rate_hz, w.normalized()))).normalized();
    }
  }
  return cap;
}

MagCaptureOptions CaptureOptionsFor(const SimOptions& walk, const WalkerTruth& walker) {
  MagCaptureOptions mo;
  mo.seed = walk.seed + 7919;
  mo.errors = walk.errors;
  mo.soft_iron = walker.soft_iron;
  mo.hard_iron_ut = walker.hard_iron_ut;
  mo.field_ut = walk.earth_field_ut;
  mo.inclination_deg = walk.inclination_deg;
  return mo;
}

}  // namespace headway::sim
