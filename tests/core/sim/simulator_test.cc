#include "core/sim/simulator.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>

#include "core/geometry.h"
#include "gtest/gtest.h"
#include "tests/sim_truth.h"

namespace headway::sim {
namespace {

struct Walk {
  std::vector<ImuSample> imu, mag;
  std::vector<PoseTruth> truth;
  std::vector<StepTruth> steps;
  std::vector<BeaconFix> fixes;
  std::vector<BeaconScan> scans;
};

Walk RunWalk(const SimOptions& o, WalkerTruth* walker = nullptr, double* seconds = nullptr) {
  std::string error;
  EXPECT_TRUE(o.IsValid(&error)) << error;
  const auto t0 = std::chrono::steady_clock::now();
  Simulator sim(o);
  Walk w;
  SimEvent e;
  while (sim.Next(&e)) {
    if (auto* s = std::get_if<ImuSample>(&e)) (s->has_accel ? w.imu : w.mag).push_back(*s);
    if (auto* p = std::get_if<PoseTruth>(&e)) w.truth.push_back(*p);
    if (auto* s = std::get_if<StepTruth>(&e)) w.steps.push_back(*s);
    if (auto* f = std::get_if<BeaconFix>(&e)) w.fixes.push_back(*f);
    if (auto* s = std::get_if<BeaconScan>(&e)) w.scans.push_back(*s);
  }
  if (walker) *walker = sim.walker();
  if (seconds)
    *seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return w;
}

// Truth pose at or just before t (truth is on the IMU grid).
const PoseTruth& TruthAt(const Walk& w, int64_t t_ns) {
  return ::headway::testing::TruthAt(w.truth, t_ns);
}

TEST(SimulatorTest, SameSeedSameStreamDifferentSeedDifferentStream) {
  SimOptions o;
  o.duration_s = 20;
  const Walk a = RunWalk(o), b = RunWalk(o);
  ASSERT_EQ(a.imu.size(), b.imu.size());
  for (size_t i = 0; i < a.imu.size(); i += 97) {
    EXPECT_EQ(a.imu[i].t_ns, b.imu[i].t_ns);
    EXPECT_EQ(a.imu[i].accel_mps2, b.imu[i].accel_mps2);
  }
  o.seed = 2;
  const Walk c = RunWalk(o);
  EXPECT_NE(a.imu[500].accel_mps2, c.imu[500].accel_mps2);
}

TEST(SimulatorTest, TenMinuteWalkWithAllFourModes) {
  SimOptions o;  // defaults: 600 s, four modes in equal parts
  double seconds = 0;
  const Walk w = RunWalk(o, nullptr, &seconds);
  std::printf("600 s walk simulated in %.2f s: %zu IMU, %zu mag, %zu steps, %zu fixes\n", seconds,
              w.imu.size(), w.mag.size(), w.steps.size(), w.fixes.size());
  std::map<CarryingMode, int> modes;
  for (const PoseTruth& p : w.truth) ++modes[p.mode];
  EXPECT_EQ(modes.size(), 4u);
  for (const auto& [m, n] : modes) EXPECT_GT(n, 0.2 * w.truth.size()) << CarryingModeName(m);
  // Rates: ~100 Hz IMU and ~50 Hz magnetometer with a few dropped samples.
  EXPECT_NEAR(w.imu.size(), 60000, 300);
  EXPECT_NEAR(w.mag.size(), 30000, 150);
  EXPECT_LT(w.imu.size(), 60000u);  // drops happen
  for (size_t i = 1; i < w.imu.size(); ++i) ASSERT_GT(w.imu[i].t_ns, w.imu[i - 1].t_ns);
  // Step frequency within the configured band and lengths plausible.
  for (const StepTruth& s : w.steps) {
    ASSERT_GE(s.frequency_hz, o.step_freq_min_hz);
    ASSERT_LE(s.frequency_hz, o.step_freq_max_hz);
  }
  EXPECT_GT(w.steps.size(), 800u);
  EXPECT_LT(w.steps.size(), 1300u);
}

TEST(SimulatorTest, AccelerometerReadsGravityAtRest) {
  SimOptions o;
  o.duration_s = 1.8;  // inside the initial stand
  o.initial_stand_s = 2.0;
  WalkerTruth walker;
  const Walk w = RunWalk(o, &walker);
  double sum = 0, sum_unbiased = 0;
  for (const ImuSample& s : w.imu) {
    sum += s.accel_mps2.norm();
    sum_unbiased += (s.accel_mps2 - walker.accel_bias_mps2).norm();
  }
  EXPECT_NEAR(sum_unbiased / w.imu.size(), 9.81, 0.01);
  // The bias shows up as a static offset of at most a few of its sigmas.
  EXPECT_NEAR(sum / w.imu.size(), 9.81, 4 * 0.05 * std::sqrt(3.0));
  EXPECT_TRUE(w.steps.empty());
}

TEST(SimulatorTest, IntegratedGyroscopeFollowsTheTruthAttitude) {
  SimOptions o;
  o.duration_s = 120;
  o.errors.gyro_bias_radps = 0;  // isolate the kinematics from bias
  o.errors.gyro_bias_walk_radps_per_sqrt_s = 0;
  const Walk w = RunWalk(o);
  // Integrate over 10 s windows in every mode (mode changes at 0, 30, 60, 90).
  for (double start_s = 5; start_s < 110; start_s += 25) {
    size_t i = 0;
    while (w.imu[i].t_ns < o.start_time_ns + SToNs(start_s)) ++i;
    Eigen::Quaterniond q = TruthAt(w, w.imu[i].t_ns).device_to_map;
    const int64_t end = w.imu[i].t_ns + SToNs(10);
    for (++i; i < w.imu.size() && w.imu[i].t_ns <= end; ++i) {
      const double dt = NsToS(w.imu[i].t_ns - w.imu[i - 1].t_ns);
      const Eigen::Vector3d rot = w.imu[i].gyro_radps * dt;
      if (rot.norm() > 0)
        q = q * Eigen::Quaterniond(Eigen::AngleAxisd(rot.norm(), rot.normalized()));
    }
    const double err_deg =
        q.angularDistance(TruthAt(w, w.imu[i - 1].t_ns).device_to_map) * kDegPerRad;
    EXPECT_LT(err_deg, 1.5) << "window at " << start_s << " s";
  }
}

// A phone moved from one carrying pose to another turns at most a few
// radians per second, whichever way round the two poses lie. Seed 7's
// Table-5 walk had the phone turn by 3 rad within one 10 ms sample at its
// swinging -> pocket change, and the AHRS lost its attitude for 20 s.
TEST(SimulatorTest, ModeChangesTurnThePhoneSmoothly) {
  const CarryingMode all[] = {CarryingMode::kHandheld, CarryingMode::kCalling,
                              CarryingMode::kSwinging, CarryingMode::kPocket};
  double worst = 0;
  for (CarryingMode from : all) {
    for (CarryingMode to : all) {
      if (from == to) continue;
      for (uint64_t seed = 1; seed <= 25; ++seed) {
        SimOptions o;
        o.seed = seed;
        o.duration_s = 9;
        o.modes = {{0, from}, {4, to}};
        o.errors.gyro_bias_radps = 0;
        o.errors.gyro_bias_walk_radps_per_sqrt_s = 0;
        const Walk w = RunWalk(o);
        for (size_t i = 1; i < w.truth.size(); ++i) {
          const double dt = NsToS(w.truth[i].t_ns - w.truth[i - 1].t_ns);
          if (dt <= 0) continue;
          const double rate =
              w.truth[i].device_to_map.angularDistance(w.truth[i - 1].device_to_map) / dt;
          worst = std::max(worst, rate);
          ASSERT_LT(rate, 12.0) << CarryingModeName(from) << " -> " << CarryingModeName(to)
                                << ", seed " << seed << ", t " << NsToS(w.truth[i].t_ns) << " s";
        }
      }
    }
  }
  std::printf("fastest turn of the phone through a mode change: %.1f rad/s\n", worst);
}

// A phone's accelerometer reads its sample interval's mean force, and a
// walker's arm neither stops dead nor changes speed in a grid step: no
// reading of ordinary walking, stops and cadence changes included, exceeds
// 3 g. (The arm once stopped dead at every stop and jerked at every change
// of cadence: readings of 20 g, taken for steps by the detector's
// amplitude and hiding the next ones.)
TEST(SimulatorTest, AccelerationStaysPhysicalThroughStopsAndCadenceChanges) {
  for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kCalling,
                            CarryingMode::kSwinging, CarryingMode::kPocket}) {
    for (uint64_t seed = 1; seed <= 3; ++seed) {
      SimOptions o;
      o.seed = seed;
      o.duration_s = 150;
      o.stop_probability = 0.5;  // many stops
      o.modes = {{0, mode}};
      const Walk w = RunWalk(o);
      double worst = 0;
      for (const ImuSample& s : w.imu) worst = std::max(worst, s.accel_mps2.norm());
      EXPECT_LT(worst, 3 * 9.81) << CarryingModeName(mode) << ", seed " << seed;
    }
  }
}

TEST(SimulatorTest, VerticalAccelerationPeaksMatchTruthSteps) {
  // An independent check of the gait: count peaks of the gravity-direction
  // specific force (true attitude) and compare with the truth step count.
  SimOptions o;
  o.duration_s = 120;
  o.modes = {{0, CarryingMode::kHandheld}};
  o.stop_probability = 0;
  const Walk w = RunWalk(o);
  int peaks = 0;
  double prev2 = 0, prev1 = 0;
  int64_t last_peak = 0;
  double lp = 9.81;
  for (const ImuSample& s : w.imu) {
    const Eigen::Quaterniond& q = TruthAt(w, s.t_ns).device_to_map;
    const double up = (q * s.accel_mps2).z();
    lp += 0.3 * (up - lp);  // light smoothing of sensor noise
    if (prev1 > prev2 && prev1 >= lp && prev1 > 9.81 + 1.0 && s.t_ns - last_peak > 300'000'000) {
      ++peaks;
      last_peak = s.t_ns;
    }
    prev2 = prev1;
    prev1 = lp;
  }
  EXPECT_NEAR(peaks, static_cast<double>(w.steps.size()), 0.02 * w.steps.size() + 1);
}

TEST(SimulatorTest, WalkStaysInFreeSpaceAndStepsAddUpToDistance) {
  SimOptions o;
  o.duration_s = 300;
  o.random_route = true;
  o.seed = 11;
  const Walk w = RunWalk(o);
  const OfficeLayout& office = BuiltInOffice();
  double path = 0;
  for (size_t i = 1; i < w.truth.size(); ++i) {
    const Eigen::Vector2d a = w.truth[i - 1].position_m.head<2>(),
                          b = w.truth[i].position_m.head<2>();
    ASSERT_EQ(CountWallCrossings(office, a, b), 0) << "crossed a wall at t=" << w.truth[i].t_ns;
    path += (b - a).norm();
  }
  double stepped = 0;
  for (const StepTruth& s : w.steps) stepped += s.length_m;
  EXPECT_NEAR(stepped, path, 0.03 * path);  // the last partial step and stops
}

TEST(SimulatorTest, MagneticFieldMagnitudeSpansTheIndoorRange) {
  SimOptions o;
  o.duration_s = 300;
  WalkerTruth walker;
  const Walk w = RunWalk(o, &walker);
  const Eigen::Matrix3d inv = walker.soft_iron.inverse();
  double lo = 1e9, hi = 0;
  for (const ImuSample& m : w.mag) {
    const double b = (inv * (m.mag_ut - walker.hard_iron_ut)).norm();
    lo = std::min(lo, b);
    hi = std::max(hi, b);
  }
  EXPECT_GE(lo, o.earth_field_ut - o.disturbance_max_ut - 1.5);
  EXPECT_LE(hi, o.earth_field_ut + o.disturbance_max_ut + 1.5);
  EXPECT_GT(hi - lo, 8.0);  // the disturbance is really there
}

TEST(SimulatorTest, BeaconFixesAreNearTheWalker) {
  SimOptions o;
  o.duration_s = 120;
  const Walk w = RunWalk(o);
  ASSERT_GT(w.fixes.size(), 60u);
  std::vector<double> err;
  for (const BeaconFix& f : w.fixes) {
    err.push_back((Eigen::Vector2d(f.x_m, f.y_m) - TruthAt(w, f.t_ns).position_m.head<2>()).norm());
  }
  std::sort(err.begin(), err.end());
  EXPECT_LT(err[err.size() / 2], 8.0);
  EXPECT_GT(err[err.size() / 2], 0.3);  // fixes are noisy, not the truth
}

TEST(SimulatorTest, OptionsValidationNamesTheField) {
  SimOptions o;
  std::string error;
  o.step_freq_max_hz = 1.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("step_freq"), std::string::npos);
  o = SimOptions();
  o.modes = {{10, CarryingMode::kPocket}, {5, CarryingMode::kCalling}};
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("modes"), std::string::npos);
}

TEST(MagCaptureTest, TwoAxisRotationCoversTwoCircles) {
  MagCaptureOptions o;
  const MagCapture cap = SimulateMagCapture(o);
  EXPECT_EQ(cap.samples.size(), 400u);
  const Eigen::Matrix3d inv = cap.soft_iron.inverse();
  for (const ImuSample& s : cap.samples) {
    EXPECT_NEAR((inv * (s.mag_ut - cap.hard_iron_ut)).norm(), cap.field_ut, 2.0);
    EXPECT_NEAR(s.accel_mps2.norm(), 9.81, 0.1);
  }
}

}  // namespace
}  // namespace headway::sim
