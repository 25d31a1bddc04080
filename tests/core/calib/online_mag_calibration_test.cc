#include "core/calib/online_mag_calibration.h"

#include <cstdio>
#include <cstring>
#include <optional>
#include <random>

#include "core/geometry.h"
#include "core/io/sensor_stream.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"

namespace headway::calib {
namespace {

// "Converged": the hard iron within 5 uT of the truth (the simulated indoor
// field departs from the Earth's by up to 10 uT, which biases any fit by a
// few uT; 5 uT is at most ~10 deg of heading, usually far less).
constexpr double kGoodUt = 5.0;

struct WalkResult {
  std::optional<MagCalibration> calibration;  // what the chain ends with
  OnlineMagQuality quality;
  Eigen::Vector3d true_hard_iron_ut;
  double first_good_s = -1;   // walk time when the hard iron first came within kGoodUt
  double good_after_60s = 0;  // share of readings after 60 s with it within kGoodUt
  // RMS angle between the calibrated reading and the true device-frame
  // field after 60 s, deg (what the heading inherits).
  double direction_rms_deg = 0;
};

// Streams a simulated walk through the chain and the AHRS, as the pipeline
// does, and tracks the hard-iron error over time.
WalkResult Walk(const sim::SimOptions& so, std::optional<MagCalibration> start,
                const OnlineMagSettings& settings = {}, double start_error_ut = 0) {
  sim::Simulator sim(so);
  WalkResult out;
  out.true_hard_iron_ut = sim.walker().hard_iron_ut;
  if (start) start->hard_iron_ut = out.true_hard_iron_ut + Eigen::Vector3d(start_error_ut, 0, 0);
  MagCalibrationChain chain(start, settings);
  MadgwickAhrs ahrs;
  sim::SimEvent e;
  int64_t t0 = -1;
  int64_t late = 0, late_good = 0;
  double late_sq_rad = 0;
  const Eigen::Matrix3d true_soft_inv = sim.walker().soft_iron.inverse();
  while (sim.Next(&e)) {
    const auto* s = std::get_if<ImuSample>(&e);
    if (!s) continue;
    if (t0 < 0) t0 = s->t_ns;
    ImuSample c = *s;
    CalibrateForAhrs(&c, &chain, &ahrs);
    if (c.has_mag) {
      const std::optional<MagCalibration> cur = chain.Current();
      const bool good = cur && chain.online().quality().accepted > 0 &&
                        (cur->hard_iron_ut - out.true_hard_iron_ut).norm() < kGoodUt;
      if (good && out.first_good_s < 0) out.first_good_s = NsToS(c.t_ns - t0);
      if (NsToS(c.t_ns - t0) > 60) {
        ++late;
        late_good += good;
        const Eigen::Vector3d truth = true_soft_inv * (s->mag_ut - out.true_hard_iron_ut);
        const double a = std::atan2(c.mag_ut.cross(truth).norm(), c.mag_ut.dot(truth));
        late_sq_rad += a * a;
      }
    }
    if (c.has_accel && c.has_gyro) ahrs.Update(c);
  }
  out.good_after_60s = late ? static_cast<double>(late_good) / late : 0;
  out.direction_rms_deg = late ? std::sqrt(late_sq_rad / late) * 180 / kPi : 0;
  out.calibration = chain.Current();
  out.quality = chain.online().quality();
  return out;
}

sim::SimOptions WalkOptions(uint64_t seed) {
  sim::SimOptions so;
  so.seed = seed;
  so.duration_s = 240;
  so.errors.soft_iron = 0;  // the online fit models hard iron only
  return so;
}

void ExpectConverged(const WalkResult& r, uint64_t seed) {
  ASSERT_TRUE(r.calibration.has_value()) << "seed " << seed;
  std::printf("seed %d: within %.0f uT at %.1f s, %.1f %% of the time after 60 s, final %.2f uT\n",
              static_cast<int>(seed), kGoodUt, r.first_good_s, 100 * r.good_after_60s,
              (r.calibration->hard_iron_ut - r.true_hard_iron_ut).norm());
  // Stated in docs/heading.md: within 60 s of walking, and then (nearly)
  // always.
  EXPECT_GE(r.first_good_s, 0) << "seed " << seed;
  EXPECT_LT(r.first_good_s, 60.0) << "seed " << seed;
  EXPECT_GE(r.good_after_60s, 0.95) << "seed " << seed;
  EXPECT_LT((r.calibration->hard_iron_ut - r.true_hard_iron_ut).norm(), kGoodUt) << "seed " << seed;
}

OnlineMagSettings SimSite() {
  OnlineMagSettings s;
  s.expected_field_ut = 42;  // the simulator's site
  s.expected_dip_deg = 46;
  return s;
}

TEST(OnlineMagCalibrationTest, ConvergesFromNothingWhileWalking) {
  for (uint64_t seed : {1, 2, 3}) {
    const WalkResult r = Walk(WalkOptions(seed), std::nullopt, SimSite());
    ExpectConverged(r, seed);
    EXPECT_NEAR(r.quality.field_ut, 42, 3) << "seed " << seed;
  }
}

// Without the site's field a phone turned only about the vertical leaves b
// along the vertical to the weak prior: slower (docs/heading.md), but it
// gets there.
// With a 10 s settled interval the full fit runs every 10 s once settled,
// and the 2 s consistency checks run in between; at the default (2 s, the
// check interval) every check is a fit.
// Both converge.
TEST(OnlineMagCalibrationTest, ASettledCalibrationFitsLessOften) {
  OnlineMagSettings s = SimSite();
  s.settled_refit_interval_s = 10;
  const WalkResult settled = Walk(WalkOptions(1), std::nullopt, s);
  s.settled_refit_interval_s = s.refit_interval_s;
  const WalkResult every = Walk(WalkOptions(1), std::nullopt, s);
  std::printf(
      "fits %lld + checks %lld settled; fits %lld + checks %lld at 2 s\n",
      static_cast<long long>(settled.quality.fits), static_cast<long long>(settled.quality.checks),
      static_cast<long long>(every.quality.fits), static_cast<long long>(every.quality.checks));
  EXPECT_EQ(every.quality.checks, 0);
  EXPECT_GT(settled.quality.checks, 0);
  EXPECT_LT(settled.quality.fits, every.quality.fits / 2);
  ExpectConverged(settled, 1);
  ExpectConverged(every, 1);
}

TEST(OnlineMagCalibrationTest, WithoutTheSiteFieldStillConverges) {
  const WalkResult r = Walk(WalkOptions(4), std::nullopt);
  ASSERT_TRUE(r.calibration.has_value());
  std::printf("no site field: within %.0f uT at %.1f s, %.1f %% of the time after 60 s\n", kGoodUt,
              r.first_good_s, 100 * r.good_after_60s);
  EXPECT_GE(r.first_good_s, 0);
  EXPECT_LT((r.calibration->hard_iron_ut - r.true_hard_iron_ut).norm(), kGoodUt);
}

TEST(OnlineMagCalibrationTest, WrongCalibrationIsReplaced) {
  for (uint64_t seed : {5, 6}) {
    // Yesterday's calibration, 25 uT off (the Inria recordings move this much).
    ExpectConverged(Walk(WalkOptions(seed), MagCalibration{}, SimSite(), 25.0), seed);
  }
}

TEST(OnlineMagCalibrationTest, GrossErrorIsFlaggedStale) {
  // Another phone's calibration: 80 uT off.
  const WalkResult r = Walk(WalkOptions(9), MagCalibration{}, SimSite(), 80.0);
  EXPECT_GE(r.quality.stale_detections, 1);
  ExpectConverged(r, 9);
}

// A phone turned about the vertical at the simulator's site (42 uT, dip 46
// deg: 29.2 uT horizontal, -30.2 uT vertical) with a trusted offset 11 uT
// off along the vertical. The readings lie on a clean circle (no spread)
// of radius 34.9 uT, within the |B| test's 24 % of 42, but their vertical
// component is -19.2 uT: only the dip check flags it.
TEST(OnlineMagCalibrationTest, AWrongDipIsFlaggedStale) {
  for (bool check_dip : {true, false}) {
    SCOPED_TRACE(check_dip);
    OnlineMagSettings s = SimSite();
    s.check_dip = check_dip;
    OnlineMagCalibrator cal(s);
    cal.Reset(Eigen::Vector3d::Zero(), /*trusted=*/true);
    const double bh = 42 * std::cos(46 * kPi / 180), bv = -42 * std::sin(46 * kPi / 180);
    for (int k = 0; k < 300; ++k) {  // 30 s at 10 Hz, half a turn every 6 s
      const double psi = 0.5 * 0.1 * k;
      const Eigen::Vector3d m(bh * std::cos(psi), bh * std::sin(psi), bv + 11);
      cal.Update(SToNs(0.1 * k), m, Eigen::Vector3d::UnitZ());
    }
    EXPECT_EQ(cal.quality().stale_detections >= 1, check_dip);
    if (check_dip) {
      EXPECT_NEAR(cal.quality().measured_vertical_ut, bv, 3);  // after the refits
    }
  }
}

// The simulator's indoor field departs from the Earth's by up to 10 uT. (At
// 15 uT a disturbed stretch can pull the fit to a wrong centre: see
// docs/heading.md.)
TEST(OnlineMagCalibrationTest, GoodCalibrationSurvivesIndoorDisturbances) {
  sim::SimOptions so = WalkOptions(7);
  ExpectConverged(Walk(so, MagCalibration{}, SimSite(), 0.0), 7);
}

// Streams a phone held flat and turned yaw = amplitude sin(2 pi t / period)
// through `c` at 50 Hz for duration_s: the field b_enu (uT) plus the hard
// iron and 0.5 uT of noise, the gyro's rate (plus a z bias) beside it.
// `each(k)` runs after the k-th reading.
template <typename Each>
void TurnFlat(OnlineMagCalibrator* c, const Eigen::Vector3d& b_enu,
              const Eigen::Vector3d& hard_iron, double amplitude_deg, double period_s,
              double duration_s, uint32_t seed, double gyro_bias_radps, Each each) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0, 0.5);  // uT
  const double amplitude = amplitude_deg * kPi / 180;
  for (int k = 0; k <= static_cast<int>(duration_s * 50); ++k) {
    const double t = k / 50.0;
    const double yaw = amplitude * std::sin(2 * kPi * t / period_s);
    const double rate = amplitude * 2 * kPi / period_s * std::cos(2 * kPi * t / period_s);
    const Eigen::Matrix3d device_to_enu =
        Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    const int64_t t_ns = SToNs(t);
    c->Propagate(t_ns, Eigen::Vector3d(0, 0, rate + gyro_bias_radps));
    const Eigen::Vector3d m = device_to_enu.transpose() * b_enu + hard_iron +
                              Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    c->Update(t_ns, m, Eigen::Vector3d::UnitZ());
    each(k);
  }
}

// A phone held flat and turned slowly back and forth through +-60 deg (AR,
// texting) indoors, where |B| is 14 % below the site's field: the readings
// trace an arc, and a sphere fit trades the arc's centre against its radius,
// so the site-field prior pulls the centre off. The gyro's rotation between
// readings fixes the centre without any |B|.
double FlatArcHorizontalErrorUt(double pair_weight) {
  OnlineMagSettings s;
  s.expected_field_ut = 46.6;
  s.expected_dip_deg = 60.9;
  s.pair_weight = pair_weight;
  OnlineMagCalibrator c(s);
  c.Reset(Eigen::Vector3d::Zero(), /*trusted=*/false);
  const Eigen::Vector3d hard_iron(30, -20, 10);
  const double field = 40, dip = 60.9 * kPi / 180;
  const Eigen::Vector3d b_enu(0, field * std::cos(dip), -field * std::sin(dip));
  TurnFlat(&c, b_enu, hard_iron, /*amplitude_deg=*/60, /*period_s=*/20, /*duration_s=*/120,
           /*seed=*/11, /*gyro_bias_radps=*/0, [](int) {});
  EXPECT_GT(c.quality().accepted, 0);
  return (c.quality().offset_ut - hard_iron).head<2>().norm();
}

TEST(OnlineMagCalibrationTest, GyroPairsFixTheCentreOfAShortArc) {
  const double with_pairs = FlatArcHorizontalErrorUt(1.0);
  const double without = FlatArcHorizontalErrorUt(0.0);
  std::printf(
      "flat +-60 deg arc, |B| 14 %% below the site's: horizontal hard-iron error %.2f uT "
      "with gyro pairs, %.2f without\n",
      with_pairs, without);
  EXPECT_LT(with_pairs, 1.5);  // ~2 deg of heading at this field
  EXPECT_GT(without, 2 * with_pairs);
}

// Yesterday's calibration on a phone held flat and swaying +-20 deg about
// its walking direction (AR, texting): a trusted offset 20 uT off against
// the horizontal field (22.6 uT here). The readings keep |B| at ~40.8 uT
// (the vertical 40.7 uT and what is left of the horizontal), within the
// site's tolerance, with the site's dip and little radial spread over the
// arc, so the radial and dip checks pass it (Thibaud's NoDist AR walk
// starts so: 40.75 uT at the first fit); only the gyro's rotation between
// readings shows the offset wrong (check_pairs).
struct FlatStaleRun {
  int64_t stale_detections = 0;
  double error_at_40s_ut = 0, error_at_60s_ut = 0;  // horizontal
};
// start_error_ut: how far the trusted offset is off against the horizontal
// field; gyro_bias_radps: a z bias the gyro feeds the pairs uncorrected.
FlatStaleRun FlatWithAStaleOffset(bool check_pairs, double start_error_ut = 20,
                                  double gyro_bias_radps = 0) {
  OnlineMagSettings s;
  s.expected_field_ut = 46.6;
  s.expected_dip_deg = 60.9;
  s.check_pairs = check_pairs;
  OnlineMagCalibrator c(s);
  const Eigen::Vector3d hard_iron(30, -20, 10);
  c.Reset(hard_iron + Eigen::Vector3d(0, start_error_ut, 0), /*trusted=*/true);
  const double field = 46.6, dip = 60.9 * kPi / 180;
  const Eigen::Vector3d b_enu(0, field * std::cos(dip), -field * std::sin(dip));
  FlatStaleRun out;
  TurnFlat(&c, b_enu, hard_iron, /*amplitude_deg=*/20, /*period_s=*/10, /*duration_s=*/60,
           /*seed=*/12, gyro_bias_radps, [&](int k) {
             const double error_ut = (c.quality().offset_ut - hard_iron).head<2>().norm();
             if (k == 40 * 50) out.error_at_40s_ut = error_ut;
             if (k == 60 * 50) out.error_at_60s_ut = error_ut;
           });
  out.stale_detections = c.quality().stale_detections;
  return out;
}

TEST(OnlineMagCalibrationTest, AStaleOffsetOnAFlatPhoneIsFoundByTheGyroPairs) {
  const FlatStaleRun with = FlatWithAStaleOffset(true);
  const FlatStaleRun without = FlatWithAStaleOffset(false);
  std::printf(
      "flat +-20 deg, trusted offset 20 uT off: horizontal error at 40 / 60 s %.2f / %.2f uT "
      "(stale %lld) with the pair check, %.2f / %.2f uT (stale %lld) without\n",
      with.error_at_40s_ut, with.error_at_60s_ut, static_cast<long long>(with.stale_detections),
      without.error_at_40s_ut, without.error_at_60s_ut,
      static_cast<long long>(without.stale_detections));
  EXPECT_EQ(with.stale_detections, 1);     // found once, then fitted (no check-fit alternation)
  EXPECT_EQ(without.stale_detections, 0);  // the radial and dip checks pass it
  // The buffer fills slowly at this sway (15 readings take 20 s): found at
  // ~26 s, then within 1 uT (~2.5 deg of heading at this field).
  EXPECT_LT(with.error_at_40s_ut, 1.0);
  EXPECT_GT(without.error_at_40s_ut, 5.0);  // the prior lets each fit move it ~2 uT
  EXPECT_LT(with.error_at_60s_ut, without.error_at_60s_ut / 4);
}

// The same motion with the right offset: the pair check must not call it
// stale, nor with the Nexus 5's gyro z bias (0.07 rad/s) not yet learnt by
// the AHRS, which turns every pair by up to 8 deg. (That bias pulls the
// fit itself, through its pair rows, by 1.25 uT: ~3 deg of heading here.)
// The phone turns only about z here, so this reaches the check's cheap
// least-squares exit, not its robust iterations: the stale test above does.
TEST(OnlineMagCalibrationTest, ARightOffsetIsNotCalledStaleByTheGyroPairs) {
  for (double bias : {0.0, 0.07}) {
    const FlatStaleRun r = FlatWithAStaleOffset(true, /*start_error_ut=*/0, bias);
    std::printf("right offset, gyro z bias %.2f rad/s: stale %lld, error at 60 s %.2f uT\n", bias,
                static_cast<long long>(r.stale_detections), r.error_at_60s_ut);
    EXPECT_EQ(r.stale_detections, 0) << bias;
    EXPECT_LT(r.error_at_60s_ut, bias > 0 ? 2.0 : 1.0) << bias;
  }
}

// A phone pitched 25 deg, turned +-20 deg about the vertical with a small
// roll wobble: the pairs see an offset error across the axis the phone turns
// about, and hardly one along it (the wobble's +-2 deg). The check counts
// only what the pairs determine, so an error along that axis, which nothing
// else here sees either (no site field, no dip: its readings keep one
// radius), is not called stale on the pairs' poorly determined guess, and
// the same error across the axis is. Exercises the robust iterations and
// the projection (the phone above turns exactly about z: neither runs).
int64_t TiltedTurnStaleDetections(const Eigen::Vector3d& start_error_device_ut) {
  OnlineMagSettings s;  // no site field: only the spread and pair checks
  OnlineMagCalibrator c(s);
  const Eigen::Vector3d hard_iron(30, -20, 10);
  c.Reset(hard_iron + start_error_device_ut, /*trusted=*/true);
  const Eigen::Vector3d b_enu(0, 22.6, -40.7);
  std::mt19937 rng(13);
  std::normal_distribution<double> noise(0, 0.5);  // uT
  const double pitch = 25 * kPi / 180, yaw_amplitude = 20 * kPi / 180, wobble = 2 * kPi / 180;
  auto device_to_enu = [&](double t) {
    return Eigen::Matrix3d(
        Eigen::AngleAxisd(yaw_amplitude * std::sin(2 * kPi * t / 10), Eigen::Vector3d::UnitZ()) *
        Eigen::AngleAxisd(pitch + wobble * std::sin(2 * kPi * t / 1.3), Eigen::Vector3d::UnitX()));
  };
  for (int k = 1; k <= 60 * 50; ++k) {
    const double t = k / 50.0;
    const Eigen::Matrix3d r = device_to_enu(t);
    // The body rate over the last 20 ms, as the gyro gives it.
    const Eigen::AngleAxisd turn(device_to_enu(t - 0.02).transpose() * r);
    c.Propagate(SToNs(t), turn.axis() * turn.angle() / 0.02);
    c.Update(
        SToNs(t),
        r.transpose() * b_enu + hard_iron + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)),
        r.transpose() * Eigen::Vector3d::UnitZ());
  }
  return c.quality().stale_detections;
}

TEST(OnlineMagCalibrationTest, ThePairCheckCountsOnlyTheDirectionsThePairsDetermine) {
  // The vertical in the device frame at rest: the axis the phone turns about.
  const Eigen::Vector3d axis =
      Eigen::AngleAxisd(25 * kPi / 180, Eigen::Vector3d::UnitX()).inverse() *
      Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d across = axis.cross(Eigen::Vector3d::UnitX()).normalized();
  const int64_t along_axis = TiltedTurnStaleDetections(20 * axis);
  const int64_t across_axis = TiltedTurnStaleDetections(20 * across);
  std::printf(
      "tilted turn, trusted offset 20 uT off: stale %lld along the turning axis, %lld across\n",
      static_cast<long long>(along_axis), static_cast<long long>(across_axis));
  EXPECT_EQ(along_axis, 0);
  EXPECT_GE(across_axis, 1);
}

TEST(OnlineMagCalibrationTest, DisabledPassesTheStoredCalibrationThrough) {
  OnlineMagSettings s;
  s.enabled = false;
  MagCalibration stored;
  stored.hard_iron_ut = Eigen::Vector3d(1, 2, 3);
  MagCalibrationChain chain(stored, s);
  double moved = 0;
  const Eigen::Vector3d m =
      chain.Apply(0, Eigen::Vector3d(11, 12, 13), Eigen::Vector3d::Zero(), &moved);
  EXPECT_EQ(m, Eigen::Vector3d(10, 10, 10));
  EXPECT_EQ(moved, 0);
  ASSERT_TRUE(chain.Current().has_value());
  EXPECT_EQ(chain.Current()->hard_iron_ut, stored.hard_iron_ut);
}

TEST(OnlineMagCalibrationTest, StateRoundTripContinuesIdentically) {
  sim::SimOptions so = WalkOptions(8);
  so.duration_s = 60;
  sim::Simulator sim(so);
  OnlineMagCalibrator a;
  std::optional<OnlineMagCalibrator> b;
  sim::SimEvent e;
  int n = 0;
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  while (sim.Next(&e)) {
    const auto* s = std::get_if<ImuSample>(&e);
    if (!s) continue;
    if (s->has_gyro) {
      a.Propagate(s->t_ns, s->gyro_radps);
      if (b) b->Propagate(s->t_ns, s->gyro_radps);
    }
    if (!s->has_mag) continue;
    a.Update(s->t_ns, s->mag_ut, up);
    if (++n == 1000) {
      StateWriter w;
      a.SaveState(&w);
      a.SaveGyroState(&w);
      a.SaveCadenceState(&w);
      a.SaveSoftIronState(&w);
      a.SavePairGateState(&w);
      const std::string bytes = w.Take();
      StateReader r(bytes);
      b.emplace();
      b->LoadState(&r);
      b->LoadGyroState(&r);
      b->LoadCadenceState(&r);
      b->LoadSoftIronState(&r);
      b->LoadPairGateState(&r);
      ASSERT_FALSE(r.failed());
      ASSERT_TRUE(r.at_end());
    } else if (b) {
      b->Update(s->t_ns, s->mag_ut, up);
    }
  }
  ASSERT_TRUE(b.has_value());
  EXPECT_GT(a.quality().fits, 0);
  EXPECT_EQ(a.quality().offset_ut, b->quality().offset_ut);
  EXPECT_EQ(a.quality().accepted, b->quality().accepted);
}

TEST(OnlineMagCalibrationTest, TruncatedStateFails) {
  OnlineMagCalibrator a;
  StateWriter w;
  a.SaveState(&w);
  std::string bytes = w.Take();
  bytes.resize(bytes.size() / 2);
  StateReader r(bytes);
  OnlineMagCalibrator b;
  b.LoadState(&r);
  EXPECT_TRUE(r.failed());
}

// The buffer keeps floats: a snapshot whose readings a float cannot hold
// is damage, refused rather than loaded as infinities.
TEST(OnlineMagCalibrationTest, AReadingPastFloatRangeInAStateFails) {
  OnlineMagCalibrator a;
  const Eigen::Vector3d marked(12.5, -7.25, 33.0);  // exact in float and double
  a.Update(0, marked, Eigen::Vector3d::UnitZ());
  // Due (1 s later) and novel, but no magnetometer reads 5e6 uT: ignored.
  a.Update(1'000'000'000, Eigen::Vector3d(5e6, 0, 0), Eigen::Vector3d::UnitZ());
  EXPECT_EQ(a.quality().samples, 1);
  StateWriter w;
  a.SaveState(&w);
  const std::string good = w.Take();
  {
    StateReader r(good);
    OnlineMagCalibrator b;
    b.LoadState(&r);
    EXPECT_FALSE(r.failed());
  }
  char pattern[16];
  const double x = marked.x(), y = marked.y(), huge = 1e300;
  std::memcpy(pattern, &x, 8);
  std::memcpy(pattern + 8, &y, 8);
  const size_t at = good.find(std::string(pattern, 16));
  ASSERT_NE(at, std::string::npos);
  std::string bad = good;
  std::memcpy(&bad[at], &huge, 8);
  StateReader r(bad);
  OnlineMagCalibrator b;
  b.LoadState(&r);
  EXPECT_TRUE(r.failed());
}

// A finite but absurd gyro rate (1e300 rad/s) overflows the integrated
// rotation: the run ends there, and the state stays one a snapshot holds.
TEST(OnlineMagCalibrationTest, AnAbsurdGyroRateEndsTheRunWithoutPoisoningTheState) {
  OnlineMagCalibrator a;
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  int64_t t = 0;
  for (int i = 0; i < 300; ++i, t += 10'000'000) {
    a.Propagate(t, i == 150 ? Eigen::Vector3d(1e300, 0, 0) : Eigen::Vector3d(0, 0, 0.5));
    // A field turning with the phone, 40 uT.
    const double yaw = 0.5 * 1e-9 * static_cast<double>(t);
    a.Update(t, Eigen::Vector3d(40 * std::sin(yaw), 40 * std::cos(yaw), -20), up);
  }
  StateWriter w;
  a.SaveState(&w);
  a.SaveGyroState(&w);
  const std::string bytes = w.Take();
  StateReader r(bytes);
  OnlineMagCalibrator b;
  b.LoadState(&r);
  b.LoadGyroState(&r);
  EXPECT_FALSE(r.failed());
  EXPECT_GT(a.quality().samples, 10);
}

TEST(OnlineMagSettingsTest, IsValidNamesTheField) {
  std::string error;
  EXPECT_TRUE(OnlineMagSettings{}.IsValid(&error));
  OnlineMagSettings s;
  s.buffer_size = 3;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("buffer_size"), std::string::npos) << error;
  s = {};
  s.expected_field_ut = -1;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("expected_field_ut"), std::string::npos) << error;
}

// Readings of a phone turned through every attitude (a capture's motion,
// not a walk's), with a soft iron of a few % that no hard iron takes out.
struct SoftIronRun {
  Eigen::Matrix3d soft_iron;  // the truth: raw = W field + h
  OnlineMagQuality quality;
  double deviation_before = 0, deviation_after = 0;  // |S W / mean - I|, max entry
};
SoftIronRun TurnedEverywhere(bool soft_iron, double start_error_ut) {
  std::mt19937 rng(3);
  std::normal_distribution<double> normal(0, 1);
  SoftIronRun out;
  out.soft_iron << 1.03, 0.04, -0.03, 0.04, 0.97, 0.02, -0.03, 0.02, 1.0;
  const Eigen::Vector3d h(20, -10, 5);
  const Eigen::Vector3d field(0, 42 * std::cos(46 * kPi / 180), -42 * std::sin(46 * kPi / 180));
  OnlineMagSettings s = SimSite();
  s.soft_iron = soft_iron;
  s.pair_weight = 0;  // no gyro here
  OnlineMagCalibrator c(s);
  c.Reset(h + Eigen::Vector3d(start_error_ut, 0, 0), true);
  for (int i = 0; i < 3000; ++i) {
    Eigen::Quaterniond q(normal(rng), normal(rng), normal(rng), normal(rng));
    q.normalize();
    const Eigen::Vector3d noise(normal(rng), normal(rng), normal(rng));
    c.Update(int64_t{i} * 100'000'000, out.soft_iron * (q.conjugate() * field) + h + 0.3 * noise,
             q.conjugate() * Eigen::Vector3d::UnitZ());
  }
  auto deviation = [](const Eigen::Matrix3d& m) {
    return (m / (m.trace() / 3) - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  };
  out.quality = c.quality();
  out.deviation_before = deviation(out.soft_iron);
  out.deviation_after = deviation(c.quality().soft_iron * out.soft_iron);
  return out;
}

TEST(OnlineMagCalibrationTest, SoftIronIsLearntWhenTheMotionCoversEveryAxis) {
  for (double start_error_ut : {0.0, 5.0}) {
    const SoftIronRun on = TurnedEverywhere(true, start_error_ut);
    std::printf("start %.0f uT off: soft iron %.3f -> %.3f (%lld of %lld fits kept)\n",
                start_error_ut, on.deviation_before, on.deviation_after,
                static_cast<long long>(on.quality.soft_accepted),
                static_cast<long long>(on.quality.soft_fits));
    EXPECT_GE(on.quality.soft_accepted, 1);
    EXPECT_LT(on.deviation_after, 0.3 * on.deviation_before);
    EXPECT_LT(on.quality.residual_ut, 0.6);  // the readings' noise is 0.3 uT per axis
  }
  const SoftIronRun off = TurnedEverywhere(false, 0);
  EXPECT_EQ(off.quality.soft_fits, 0);
  EXPECT_EQ(off.quality.soft_iron, Eigen::Matrix3d::Identity());
}

// Walking observes the soft iron poorly: steady carrying traces a ring of
// directions, which many wrong corrections round off, and the turns at
// carrying-mode changes are brief and disturbed. Fits that do not explain
// the readings that follow them stay on probation and are dropped, so
// turning it on must not make a walk's field direction worse.
TEST(OnlineMagCalibrationTest, SoftIronOnAWalkDoesNoHarm) {
  for (uint64_t seed : {4, 5, 6}) {
    sim::SimOptions so = WalkOptions(seed);
    so.errors.soft_iron = 0.05;
    OnlineMagSettings s = SimSite();
    const WalkResult off = Walk(so, std::nullopt, s);
    s.soft_iron = true;
    const WalkResult on = Walk(so, std::nullopt, s);
    std::printf(
        "seed %d: field direction %.2f deg hard iron only, %.2f deg with soft iron "
        "(%lld of %lld fits kept)\n",
        static_cast<int>(seed), off.direction_rms_deg, on.direction_rms_deg,
        static_cast<long long>(on.quality.soft_accepted),
        static_cast<long long>(on.quality.soft_fits));
    EXPECT_EQ(off.quality.soft_fits, 0) << "seed " << seed;
    EXPECT_LE(on.direction_rms_deg, off.direction_rms_deg + 0.2) << "seed " << seed;
    ExpectConverged(on, seed);
  }
}

TEST(OnlineMagCalibrationTest, SoftIronStateRoundTrips) {
  OnlineMagSettings s = SimSite();
  s.soft_iron = true;
  OnlineMagCalibrator a(s);
  a.Reset(Eigen::Vector3d(1, 2, 3), true);
  // Drive it to an accepted soft-iron fit on the capture-like motion.
  std::mt19937 rng(5);
  std::normal_distribution<double> normal(0, 1);
  Eigen::Matrix3d w;
  w << 1.04, 0.03, 0, 0.03, 0.96, 0, 0, 0, 1.0;
  const Eigen::Vector3d field(0, 29, -30);
  auto reading = [&](int i, OnlineMagCalibrator* c) {
    Eigen::Quaterniond q(normal(rng), normal(rng), normal(rng), normal(rng));
    q.normalize();
    c->Update(int64_t{i} * 100'000'000, w * (q.conjugate() * field) + Eigen::Vector3d(1, 2, 3),
              q.conjugate() * Eigen::Vector3d::UnitZ());
  };
  int i = 0;
  for (; i < 3000 && a.quality().soft_accepted == 0; ++i) reading(i, &a);
  ASSERT_GT(a.quality().soft_accepted, 0);
  StateWriter w1;
  a.SaveState(&w1);
  a.SaveGyroState(&w1);
  a.SaveCadenceState(&w1);
  a.SaveSoftIronState(&w1);
  a.SavePairGateState(&w1);
  const std::string bytes = w1.Take();
  OnlineMagCalibrator b(s);
  StateReader r(bytes);
  b.LoadState(&r);
  b.LoadGyroState(&r);
  b.LoadCadenceState(&r);
  b.LoadSoftIronState(&r);
  b.LoadPairGateState(&r);
  ASSERT_FALSE(r.failed());
  EXPECT_EQ(b.quality().soft_iron, a.quality().soft_iron);
  const Eigen::Vector3d m(30, -4, 12);
  EXPECT_EQ(b.Apply(m), a.Apply(m));
  // Both go on identically (same readings from here on).
  const std::mt19937 saved = rng;
  const std::normal_distribution<double> saved_normal = normal;
  for (int k = 0; k < 300; ++k) reading(i + k, &a);
  rng = saved;
  normal = saved_normal;
  for (int k = 0; k < 300; ++k) reading(i + k, &b);
  EXPECT_EQ(b.quality().soft_iron, a.quality().soft_iron);
  EXPECT_EQ(b.quality().offset_ut, a.quality().offset_ut);
  // A correction that is not a symmetric, well-conditioned matrix is damage.
  StateWriter w2;
  Eigen::Matrix3d bad = Eigen::Matrix3d::Identity();
  bad(0, 1) = 0.5;
  const Eigen::Matrix3d eye = Eigen::Matrix3d::Identity();
  w2(bad, int64_t{1}, int64_t{1}, int64_t{0}, uint8_t{0}, eye, Eigen::Vector3d(0, 0, 0), 0.0,
     int64_t{0}, Eigen::Vector3d(0, 0, 0));
  const std::string bad_bytes = w2.Take();
  StateReader r2(bad_bytes);
  OnlineMagCalibrator c(s);
  c.LoadSoftIronState(&r2);
  EXPECT_TRUE(r2.failed());
}

}  // namespace
}  // namespace headway::calib
