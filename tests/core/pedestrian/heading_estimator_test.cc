#include "core/pedestrian/heading_estimator.h"

#include "core/geometry.h"
#include "core/pedestrian/madgwick_ahrs.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"
#include "tests/sim_truth.h"

namespace headway {
namespace {

// Walking-heading RMSE (deg) of the pipeline AHRS -> steps -> heading on a
// simulated walk in one carrying mode.
double SimulatedHeadingRmseDeg(CarryingMode mode, const HeadingSettings& settings,
                               double drop_probability) {
  sim::SimOptions o;
  o.duration_s = 120;
  o.errors.drop_probability = drop_probability;
  o.modes = {{0, mode}};
  o.errors.hard_iron_ut = 0;  // calibrated magnetometer
  o.errors.soft_iron = 0;
  const std::vector<PoseTruth> truth = ::headway::testing::SimulateTruthPoses(o);
  ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
  MadgwickAhrs ahrs;
  StepDetector steps;
  HeadingEstimator heading(settings);
  std::vector<double> err;
  SensorEvent e;
  while (*merger.Next(&e)) {
    const auto* s = std::get_if<ImuSample>(&e);
    if (!s) continue;
    ahrs.Update(*s);
    heading.AddSample(*s, ahrs.attitude());
    if (auto step = steps.Update(*s)) {
      if (auto h = heading.OnStep(*step)) {
        const PoseTruth& t = ::headway::testing::TruthAt(truth, step->t_ns);
        err.push_back(WrapPi(*h + o.declination_deg * kPi / 180 - t.walking_heading_rad));
      }
    }
  }
  double sum2 = 0;
  for (double x : err) sum2 += x * x;
  return std::sqrt(sum2 / err.size()) * kDegPerRad;
}

// With the simulator's default sensor errors (0.2 % dropped samples). The
// gait-phase sign decides each step on its own; occasional wrong signs
// remain (see docs/heading.md: 27 / 22 deg when written).
TEST(HeadingEstimatorTest, PrincipalAxisFollowsTheWalkInHandAndAtTheEar) {
  for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kCalling}) {
    const double rmse = SimulatedHeadingRmseDeg(mode, HeadingSettings(), 0.002);
    std::printf("%s: principal-axis walking heading RMSE %.1f deg\n",
                std::string(CarryingModeName(mode)).c_str(), rmse);
    EXPECT_LT(rmse, 30.0) << CarryingModeName(mode);
  }
}

// Algorithm 1 as written: documents the measured failure (the 80 dB filter
// rings for seconds and the two-step sum of a step-periodic signal nearly
// cancels), so a change that fixes it shows up here.
TEST(HeadingEstimatorTest, PaperAlgorithmIsNoBetterThanChanceOnSimulation) {
  const double rmse =
      SimulatedHeadingRmseDeg(CarryingMode::kHandheld, HeadingSettings::Paper(), 0.0);
  std::printf("handheld: paper Algorithm 1 walking heading RMSE %.1f deg\n", rmse);
  EXPECT_GT(rmse, 60.0);
}

TEST(HeadingSettingsTest, IsValidNamesTheField) {
  HeadingSettings s;
  std::string error;
  EXPECT_TRUE(s.IsValid(&error));
  EXPECT_TRUE(HeadingSettings::Paper().IsValid(&error));
  s.filter_order = 5;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("filter_order"), std::string::npos);
}

}  // namespace
}  // namespace headway
