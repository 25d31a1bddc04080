#include "core/pedestrian/walking_direction.h"

#include <cmath>
#include <cstdio>
#include <optional>

#include "core/geometry.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/pedestrian/step_detector.h"
#include "core/pipeline/pipeline.h"
#include "core/sim/simulator.h"
#include "core/state_io.h"
#include "gtest/gtest.h"
#include "tests/sim_truth.h"

namespace headway {
namespace {

struct DirectionRun {
  double rmse_deg = 0;  // over the steps at or after from_s
  int steps = 0;
};

// AHRS -> steps -> walking direction on a simulated walk; the estimator is
// told of the carrying-mode changes (as the pipeline's recogniser would).
DirectionRun SimulatedDirection(const std::vector<sim::ModeSegment>& modes, double from_s,
                                uint64_t seed = 1) {
  sim::SimOptions o;
  o.seed = seed;
  o.duration_s = 120;
  o.modes = modes;
  o.errors.hard_iron_ut = 0;  // calibrated magnetometer
  o.errors.soft_iron = 0;
  const std::vector<PoseTruth> truth = ::headway::testing::SimulateTruthPoses(o);
  ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
  MadgwickAhrs ahrs;
  StepDetector steps(StepSettingsForPositioning());
  WalkingDirectionEstimator direction;
  size_t next_change = 1;
  double sum2 = 0;
  DirectionRun run;
  SensorEvent e;
  while (*merger.Next(&e)) {
    const auto* s = std::get_if<ImuSample>(&e);
    if (!s) continue;
    if (next_change < modes.size() && NsToS(s->t_ns) >= modes[next_change].start_s) {
      direction.Reset();
      ++next_change;
    }
    ahrs.Update(*s);
    direction.AddSample(*s, ahrs.attitude());
    if (steps.Update(*s)) {
      const std::optional<double> h = direction.OnStep();
      if (!h || NsToS(s->t_ns) < from_s) continue;
      const PoseTruth& t = ::headway::testing::TruthAt(truth, s->t_ns);
      const double err = WrapPi(*h + o.declination_deg * kPi / 180 - t.walking_heading_rad);
      sum2 += err * err;
      ++run.steps;
    }
  }
  run.rmse_deg = run.steps ? std::sqrt(sum2 / run.steps) * kDegPerRad : 180;
  return run;
}

// Each mode on its own, after the first 20 s (the average settles). Chance
// is ~104 deg; the per-step principal axis of HeadingEstimator does 22-41
// deg on the same walks (docs/heading.md).
TEST(WalkingDirectionTest, FindsTheDirectionInEveryCarryingMode) {
  for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kCalling,
                            CarryingMode::kSwinging, CarryingMode::kPocket}) {
    const DirectionRun r = SimulatedDirection({{0, mode}}, 20);
    std::printf("%s: walking direction RMSE %.1f deg over %d steps\n",
                std::string(CarryingModeName(mode)).c_str(), r.rmse_deg, r.steps);
    EXPECT_GT(r.steps, 100) << CarryingModeName(mode);
    EXPECT_LT(r.rmse_deg, 20.0) << CarryingModeName(mode);
  }
}

// From the hand into the pocket at 60 s: the device-frame direction changes
// by ~90 deg or more; after a reset it is learnt again within 15 s.
TEST(WalkingDirectionTest, RelearnsAfterACarryingModeChange) {
  const DirectionRun r =
      SimulatedDirection({{0, CarryingMode::kHandheld}, {60, CarryingMode::kPocket}}, 75);
  std::printf("after the change: walking direction RMSE %.1f deg over %d steps\n", r.rmse_deg,
              r.steps);
  EXPECT_GT(r.steps, 50);
  EXPECT_LT(r.rmse_deg, 20.0);
}

// Snapshots: an estimator restored halfway answers as the one that ran on;
// a cut state is refused.
TEST(WalkingDirectionTest, StateRoundTripsMidWalk) {
  sim::SimOptions o;
  o.seed = 3;
  o.duration_s = 80;
  o.modes = {{0, CarryingMode::kSwinging}};
  ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
  MadgwickAhrs ahrs;
  StepDetector steps(StepSettingsForPositioning());
  WalkingDirectionEstimator a;
  std::optional<WalkingDirectionEstimator> b;
  int compared = 0;
  SensorEvent e;
  while (*merger.Next(&e)) {
    const auto* s = std::get_if<ImuSample>(&e);
    if (!s) continue;
    ahrs.Update(*s);
    a.AddSample(*s, ahrs.attitude());
    if (b) b->AddSample(*s, ahrs.attitude());
    if (!b && NsToS(s->t_ns) >= 40) {
      StateWriter w;
      a.SaveState(&w);
      b.emplace();
      StateReader r(w.bytes());
      b->LoadState(&r);
      ASSERT_FALSE(r.failed());
      ASSERT_TRUE(r.at_end());
      WalkingDirectionEstimator cut;
      StateReader short_read(w.bytes().substr(0, w.bytes().size() - 8));
      cut.LoadState(&short_read);
      EXPECT_TRUE(short_read.failed());
    }
    if (steps.Update(*s)) {
      const std::optional<double> ha = a.OnStep();
      if (!b) continue;
      const std::optional<double> hb = b->OnStep();
      ASSERT_EQ(ha.has_value(), hb.has_value());
      if (ha) {
        ASSERT_EQ(*ha, *hb);
        ++compared;
      }
    }
  }
  EXPECT_GT(compared, 50);
}

// A phone lying still for hours makes no step; its session must stay
// restorable (a step's sums are bounded in snapshots) and the first step
// after it must not carry hours of sums.
TEST(WalkingDirectionTest, HoursWithoutAStepStayRestorable) {
  WalkingDirectionEstimator d;
  ImuSample s;
  s.has_accel = true;
  s.accel_mps2 = Eigen::Vector3d(0, 0, 9.81);
  const Eigen::Quaterniond flat = Eigen::Quaterniond::Identity();
  for (int64_t k = 0; k < 1'000'100; ++k) {  // 2.8 h at 100 Hz
    s.t_ns = k * 10'000'000;
    d.AddSample(s, flat);
  }
  StateWriter w;
  d.SaveState(&w);
  WalkingDirectionEstimator back;
  StateReader r(w.bytes());
  back.LoadState(&r);
  EXPECT_FALSE(r.failed());
}

TEST(WalkingDirectionTest, NoAnswerBeforeItHasSeenSteps) {
  WalkingDirectionEstimator direction;
  EXPECT_FALSE(direction.OnStep().has_value());
  EXPECT_EQ(direction.confidence(), 0.0);
  EXPECT_EQ(direction.device_direction(), Eigen::Vector3d::Zero());
}

TEST(WalkingDirectionSettingsTest, IsValidNamesTheField) {
  WalkingDirectionSettings s;
  std::string error;
  EXPECT_TRUE(s.IsValid(&error));
  s.band_hz = 10;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("band_hz"), std::string::npos);
  s = WalkingDirectionSettings();
  s.axis_steps = 0;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("axis_steps"), std::string::npos);
}

}  // namespace
}  // namespace headway
