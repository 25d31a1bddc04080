#include "core/pedestrian/madgwick_ahrs.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <type_traits>
#include <vector>

#include "core/eval/metrics.h"
#include "core/geometry.h"
#include "core/pedestrian/eskf_ahrs.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"
#include "tests/sim_truth.h"

namespace headway {
namespace {

ImuSample Still(int64_t t_ns, const Eigen::Quaterniond& q, const Eigen::Vector3d& field_enu,
                const Eigen::Vector3d& gyro_bias = Eigen::Vector3d::Zero()) {
  ImuSample s;
  s.t_ns = t_ns;
  s.accel_mps2 = q.conjugate() * Eigen::Vector3d(0, 0, 9.81);
  s.gyro_radps = gyro_bias;
  s.mag_ut = q.conjugate() * field_enu;
  s.has_accel = s.has_gyro = s.has_mag = true;
  return s;
}

const Eigen::Vector3d kField(0, 30, -30);  // magnetic north, dip 45 deg

// Both AHRS designs meet the same contract.
template <typename Ahrs>
struct SettingsOf;
template <>
struct SettingsOf<MadgwickAhrs> {
  using Type = MadgwickSettings;
};
template <>
struct SettingsOf<EskfAhrs> {
  using Type = EskfSettings;
};
template <typename Ahrs>
class AhrsTest : public ::testing::Test {};
using AhrsDesigns = ::testing::Types<MadgwickAhrs, EskfAhrs>;
TYPED_TEST_SUITE(AhrsTest, AhrsDesigns);

TYPED_TEST(AhrsTest, InitialisesToTheTrueAttitudeAtRest) {
  const Eigen::Quaterniond q =
      HeadingRotation(1.0) * Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitX()));
  TypeParam ahrs;
  for (int i = 0; i < 500; ++i) ahrs.Update(Still(i * 10'000'000LL, q, kField));
  EXPECT_LT(ahrs.attitude().angularDistance(q) * kDegPerRad, 0.5);
  EXPECT_NEAR(ahrs.diagnostics().reference_dip_deg, 45.0, 0.5);
}

TYPED_TEST(AhrsTest, LearnsTheGyroscopeBiasAtRest) {
  const Eigen::Quaterniond q = HeadingRotation(-2.0);
  const Eigen::Vector3d bias(0.02, -0.03, 0.07);
  TypeParam ahrs;
  for (int i = 0; i < 100 * 300; ++i) ahrs.Update(Still(i * 10'000'000LL, q, kField, bias));
  EXPECT_LT((ahrs.gyro_bias_radps() - bias).norm(), 0.01);
  EXPECT_LT(ahrs.attitude().angularDistance(q) * kDegPerRad, 2.0);
}

TYPED_TEST(AhrsTest, RejectsADisturbedFieldAndRecoversLater) {
  const Eigen::Quaterniond q = HeadingRotation(0.5);
  typename SettingsOf<TypeParam>::Type settings;
  settings.recovery_s = 5;
  TypeParam ahrs(settings);
  int64_t t = 0;
  for (int i = 0; i < 1000; ++i, t += 10'000'000) ahrs.Update(Still(t, q, kField));
  EXPECT_FALSE(ahrs.diagnostics().magnetic_rejected);
  // A steel cabinet: the field turns 40 deg and grows by 50 %.
  const Eigen::Vector3d disturbed = HeadingRotation(0.7) * kField * 1.5;
  for (int i = 0; i < 200; ++i, t += 10'000'000) ahrs.Update(Still(t, q, disturbed));
  EXPECT_TRUE(ahrs.diagnostics().magnetic_rejected);
  EXPECT_LT(ahrs.attitude().angularDistance(q) * kDegPerRad, 1.0);  // coasting held the heading
  for (int i = 0; i < 600; ++i, t += 10'000'000) ahrs.Update(Still(t, q, disturbed));
  EXPECT_FALSE(ahrs.diagnostics().magnetic_rejected);
  EXPECT_EQ(ahrs.diagnostics().recoveries, 1);
}

// The phone turned 90 deg about x while the gyro saw nothing (a sensor
// hiccup): the filter must believe gravity and the field again.
TYPED_TEST(AhrsTest, RecoversFromARotationTheGyroDidNotSee) {
  const Eigen::Quaterniond q = HeadingRotation(0.5);
  TypeParam ahrs;
  int64_t t = 0;
  for (int i = 0; i < 1000; ++i, t += 10'000'000) ahrs.Update(Still(t, q, kField));
  const Eigen::Quaterniond turned =
      q * Eigen::Quaterniond(Eigen::AngleAxisd(kPi / 2, Eigen::Vector3d::UnitX()));
  for (int i = 0; i < 100 * 60; ++i, t += 10'000'000) ahrs.Update(Still(t, turned, kField));
  EXPECT_LT(ahrs.attitude().angularDistance(turned) * kDegPerRad, 2.0);
}

// A first calibration arrives while the filter's vertical is off (an arm
// swinging through the start-up): one reading taken against that vertical
// would set a dip reference ~30 deg wrong, and every right reading after it
// would be rejected until the recovery. The fit's own |B| and dip are the
// reference instead (Thibaud's and Guillaume's swinging walks from nothing,
// docs/heading.md).
TYPED_TEST(AhrsTest, ARecalibrationTakesTheFitsFieldAsItsReference) {
  const Eigen::Quaterniond q = HeadingRotation(0.5);
  const Eigen::Quaterniond leaning =
      q * Eigen::Quaterniond(Eigen::AngleAxisd(0.55, Eigen::Vector3d::UnitX()));  // 31.5 deg
  const Eigen::Vector3d hard_iron(12, -9, 15);  // uT, not yet known
  for (bool fitted : {true, false}) {
    SCOPED_TRACE(fitted ? "the fit's field" : "the next reading");
    TypeParam ahrs;
    int64_t t = 0;
    // Before any calibration: the raw field, and the arm's acceleration
    // taken for gravity (the vertical leans).
    for (int i = 0; i < 300; ++i, t += 10'000'000) {
      ImuSample s = Still(t, leaning, kField);
      s.mag_ut = q.conjugate() * kField + hard_iron;
      ahrs.Update(s);
    }
    ASSERT_GT(ahrs.attitude().angularDistance(q) * kDegPerRad, 20.0);
    const std::optional<FieldReference> ref =
        fitted ? std::optional<FieldReference>(FieldReference{kField.norm(), 45.0}) : std::nullopt;
    ahrs.OnMagnetometerRecalibrated(t, hard_iron.norm(), ref);
    for (int i = 0; i < 1000; ++i, t += 10'000'000) ahrs.Update(Still(t, q, kField));  // 10 s
    const double error_deg = ahrs.attitude().angularDistance(q) * kDegPerRad;
    if (fitted) {
      // (The ESKF's tilt comes back through its own gravity gate, more
      // slowly: its attitude is not this test's.)
      if constexpr (std::is_same_v<TypeParam, MadgwickAhrs>) {
        EXPECT_LT(error_deg, 1.0);
      }
      EXPECT_FALSE(ahrs.diagnostics().magnetic_rejected);
      EXPECT_NEAR(ahrs.diagnostics().reference_dip_deg, 45.0, 1.0);
    } else {
      // The failure the fit's reference removes, still there without it.
      if constexpr (std::is_same_v<TypeParam, MadgwickAhrs>) {
        EXPECT_GT(error_deg, 10.0);
      }
      EXPECT_TRUE(ahrs.diagnostics().magnetic_rejected);
      EXPECT_GT(std::abs(ahrs.diagnostics().reference_dip_deg - 45.0), 15.0);
    }
  }
}

// The first calibration of readings that were raw until then: the yaw they
// gave says nothing (~400 uT of a Nexus 5's hard iron), and the calibrated
// reading gives it at once, after the tilt is taken from the carried gravity.
TEST(MadgwickAhrsTest, TheFirstCalibrationTakesTheYawFromTheCalibratedReading) {
  const Eigen::Quaterniond q =
      HeadingRotation(2.0) * Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitX()));
  const Eigen::Vector3d hard_iron(250, -180, 350);
  const Eigen::Vector3d reading = q.conjugate() * kField;
  // A reading 3 deg from the vertical, its small horizontal part north (a
  // turn from it would look right here; its azimuth is noise in general).
  const Eigen::Vector3d steep =
      q.conjugate() * (kField.norm() * Eigen::Vector3d(0, std::sin(0.05), -std::cos(0.05)));
  struct Case {
    const char* what;
    const Eigen::Vector3d* first;
    double change_ut;
    bool turns;
  };
  // A later calibration, or a small first one (readings the phone had
  // already calibrated), leaves the yaw to the filter.
  for (const Case& c : {Case{"first, large", &reading, hard_iron.norm(), true},
                        Case{"a later one", nullptr, hard_iron.norm(), false},
                        Case{"first, small", &reading, 5.0, false},
                        Case{"first, near-vertical reading", &steep, hard_iron.norm(), false}}) {
    SCOPED_TRACE(c.what);
    MadgwickAhrs ahrs;
    int64_t t = 0;
    for (int i = 0; i < 300; ++i, t += 10'000'000) {
      ImuSample s = Still(t, q, kField);
      s.mag_ut += hard_iron;
      ahrs.Update(s);
    }
    const auto up = [&] {
      return Eigen::Vector3d(ahrs.attitude().conjugate() * Eigen::Vector3d::UnitZ());
    };
    const Eigen::Vector3d up_before = up();
    const double tilt_before_deg =
        std::acos(std::clamp(up_before.dot(q.conjugate() * Eigen::Vector3d::UnitZ()), -1.0, 1.0)) *
        kDegPerRad;
    ASSERT_GT(ahrs.attitude().angularDistance(q) * kDegPerRad, 20.0);
    ahrs.OnMagnetometerRecalibrated(t, c.change_ut, FieldReference{kField.norm(), 45.0}, c.first);
    if (c.change_ut > 10 && c.first) {
      // The tilt becomes the carried gravity's, at rest the accelerometer's
      // (the raw readings had pulled the filter's off it).
      const Eigen::Vector3d true_up = q.conjugate() * Eigen::Vector3d::UnitZ();
      EXPECT_GT((up_before - true_up).norm(), 0.01);
      EXPECT_LT((up() - true_up).norm(), 1e-3);
    } else {
      EXPECT_LT((up() - up_before).norm(), 1e-12);  // only the yaw may turn
    }
    const double error_deg = ahrs.attitude().angularDistance(q) * kDegPerRad;
    if (c.turns) {
      EXPECT_LT(error_deg, 0.5);  // the right tilt, then the reading's yaw
      EXPECT_LT(error_deg, tilt_before_deg);
    } else {
      EXPECT_GT(error_deg, 20.0);
    }
  }
}

// A phone swinging in the hand, from nothing: its raw readings carry 400
// uT of hard iron until the first calibration, 3 s into the walk. The
// start-up's gain has been following the arm's acceleration by then; the
// tilt (and the yaw taken from the calibrated reading) come from the gravity
// the gyro carries instead, and so does the start-up that follows.
TEST(MadgwickAhrsTest, AFirstCalibrationInASwingingArmTakesTheCarriedGravity) {
  const Eigen::Vector3d hard_iron(60, -70, 400);
  const auto run = [&](double gravity_tau_s) {
    std::vector<double> per_walk;
    for (uint64_t seed = 1; seed <= 6; ++seed) {
      sim::SimOptions o = ::headway::testing::OneModeWalk(CarryingMode::kSwinging, seed);
      o.duration_s = 15;
      o.initial_stand_s = 0;
      const std::vector<PoseTruth> truth = ::headway::testing::SimulateTruthPoses(o);
      const Eigen::Quaterniond to_true = HeadingRotation(o.declination_deg * kPi / 180);
      MadgwickSettings settings;
      settings.gravity_tau_s = gravity_tau_s;
      MadgwickAhrs ahrs(settings);
      bool calibrated = false;
      std::vector<double> err;  // attitude, the 6 s after the calibration
      ::headway::testing::ForEachMergedSample(o, [&](ImuSample s) {
        const double t_s = NsToS(s.t_ns - o.start_time_ns);
        if (s.has_mag && !calibrated && t_s >= 3) {
          calibrated = true;
          ahrs.OnMagnetometerRecalibrated(s.t_ns, hard_iron.norm(),
                                          FieldReference{o.earth_field_ut, o.inclination_deg},
                                          &s.mag_ut);
        }
        if (s.has_mag && !calibrated) s.mag_ut += hard_iron;
        ahrs.Update(s);
        if (calibrated && t_s < 9)
          err.push_back(
              (to_true * ahrs.attitude())
                  .angularDistance(::headway::testing::TruthAt(truth, s.t_ns).device_to_map));
      });
      per_walk.push_back(eval::WrappedRmse(err) * kDegPerRad);
    }
    return per_walk;
  };
  const std::vector<double> carried = run(MadgwickSettings().gravity_tau_s), raw = run(0);
  std::printf("attitude RMSE over the 6 s after the calibration, per walk, carried / raw:");
  for (size_t i = 0; i < carried.size(); ++i) std::printf(" %.1f/%.1f", carried[i], raw[i]);
  const double carried_median = eval::ComputeErrorStats(carried).p50;
  const double raw_median = eval::ComputeErrorStats(raw).p50;
  std::printf(" deg; medians %.1f / %.1f\n", carried_median, raw_median);
  EXPECT_LT(carried_median, 0.7 * raw_median);
}

// A finite but absurd gyro (a 50 rad/s spin for a minute) before the
// first calibration: the carried gravity stays bounded, the snapshot holding
// it loads, and the attitude after the calibration is a number.
TEST(MadgwickAhrsTest, AnAbsurdSpinLeavesTheCarriedGravityBounded) {
  MadgwickAhrs ahrs;
  int64_t t = 0;
  for (int i = 0; i < 6000; ++i, t += 10'000'000) {
    ImuSample s = Still(t, Eigen::Quaterniond::Identity(), kField);
    s.gyro_radps = Eigen::Vector3d(50, -30, 20);
    ahrs.Update(s);
  }
  StateWriter w;
  ahrs.SaveState(&w);
  ahrs.SaveGravityState(&w);
  const std::string bytes = w.Take();
  StateReader r(bytes);
  MadgwickAhrs back;
  back.LoadState(&r);
  back.LoadGravityState(&r);
  EXPECT_FALSE(r.failed());
  const Eigen::Vector3d reading = kField;
  back.OnMagnetometerRecalibrated(t, 100, FieldReference{kField.norm(), 45.0}, &reading);
  for (int i = 0; i < 100; ++i, t += 10'000'000)
    back.Update(Still(t, Eigen::Quaterniond::Identity(), kField));
  EXPECT_TRUE(back.attitude().coeffs().allFinite());
}

// Issue 12: the gyro's bias learnt while walking, not only at rest. The
// walk starts at once (no standing) and never stops; the bias (~0.04 rad/s
// per axis, 2.3 deg/s) is constant so the truth is known.
TYPED_TEST(AhrsTest, LearnsTheGyroscopeBiasWhileWalking) {
  for (uint64_t seed : {1, 2}) {
    sim::SimOptions o;
    o.seed = seed;
    o.duration_s = 300;
    o.initial_stand_s = 0;
    o.stop_probability = 0;
    o.modes = {{0, CarryingMode::kHandheld}};
    o.errors.hard_iron_ut = 0;
    o.errors.soft_iron = 0;
    o.errors.gyro_bias_walk_radps_per_sqrt_s = 0;
    const Eigen::Vector3d bias = sim::Simulator(o).walker().gyro_bias0_radps;
    TypeParam ahrs;
    double err_at_60s = -1;
    ::headway::testing::ForEachMergedSample(o, [&](const ImuSample& s) {
      ahrs.Update(s);
      if (err_at_60s < 0 && NsToS(s.t_ns - o.start_time_ns) >= 60)
        err_at_60s = (ahrs.gyro_bias_radps() - bias).norm();
    });
    const double err = (ahrs.gyro_bias_radps() - bias).norm();
    std::printf("seed %d: bias %.4f rad/s; learnt to within %.4f at 60 s, %.4f at 300 s\n",
                static_cast<int>(seed), bias.norm(), err_at_60s, err);
    EXPECT_LT(err, 0.25 * bias.norm()) << "seed " << seed;
    EXPECT_LT(err, 0.015) << "seed " << seed;  // < 0.9 deg/s
  }
}

// Median over six walks: one walk's figure moves by tens of degrees in
// swinging with the walk (the ESKF's, docs/heading.md).
TYPED_TEST(AhrsTest, TracksTheSimulatedWalkInEveryMode) {
  for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kCalling,
                            CarryingMode::kSwinging, CarryingMode::kPocket}) {
    std::vector<double> per_walk;
    for (uint64_t seed = 1; seed <= 6; ++seed) {
      const sim::SimOptions o = ::headway::testing::OneModeWalk(mode, seed);
      const std::vector<PoseTruth> truth = ::headway::testing::SimulateTruthPoses(o);
      TypeParam ahrs;
      // The AHRS references magnetic north; the truth true north.
      const Eigen::Quaterniond to_true = HeadingRotation(o.declination_deg * kPi / 180);
      std::vector<double> err;
      ::headway::testing::ForEachMergedSample(o, [&](const ImuSample& s) {
        ahrs.Update(s);
        if (NsToS(s.t_ns - o.start_time_ns) < 20) return;  // convergence
        err.push_back(
            (to_true * ahrs.attitude())
                .angularDistance(::headway::testing::TruthAt(truth, s.t_ns).device_to_map));
      });
      per_walk.push_back(eval::WrappedRmse(err) * kDegPerRad);
    }
    std::printf("%s: attitude RMSE per walk", std::string(CarryingModeName(mode)).c_str());
    for (double r : per_walk) std::printf(" %.1f", r);
    const double median = eval::ComputeErrorStats(per_walk).p50;
    std::printf(" deg, median %.1f\n", median);
    if (mode == CarryingMode::kSwinging && std::is_same_v<TypeParam, EskfAhrs>) {
      // The error-state filter's known weak mode: a swinging arm is a
      // pendulum, its accelerometer reads along the arm, and the tilt it
      // learns from that blocks the field's gates (docs/heading.md). Only
      // a collapse towards chance is guarded against here.
      EXPECT_LT(median, 45.0);
      continue;
    }
    // Arm swing is Madgwick's weak mode (centripetal acceleration, fast
    // rotation between 50 Hz magnetometer samples).
    EXPECT_LT(median, mode == CarryingMode::kSwinging ? 20.0 : 8.0) << CarryingModeName(mode);
  }
}

}  // namespace
}  // namespace headway
