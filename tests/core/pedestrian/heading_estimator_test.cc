#include "core/pedestrian/heading_estimator.h"

#include <vector>

#include "core/eval/metrics.h"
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
                               double drop_probability, uint64_t seed = 1) {
  sim::SimOptions o = ::headway::testing::OneModeWalk(mode, seed);
  o.errors.drop_probability = drop_probability;
  const std::vector<PoseTruth> truth = ::headway::testing::SimulateTruthPoses(o);
  MadgwickAhrs ahrs;
  StepDetector steps;
  HeadingEstimator heading(settings);
  std::vector<double> err;
  ::headway::testing::ForEachMergedSample(o, [&](const ImuSample& s) {
    ahrs.Update(s);
    heading.AddSample(s, ahrs.attitude());
    if (auto step = steps.Update(s)) {
      if (auto h = heading.OnStep(*step)) {
        const PoseTruth& t = ::headway::testing::TruthAt(truth, step->t_ns);
        err.push_back(WrapPi(*h + o.declination_deg * kPi / 180 - t.walking_heading_rad));
      }
    }
  });
  double sum2 = 0;
  for (double x : err) sum2 += x * x;
  return std::sqrt(sum2 / err.size()) * kDegPerRad;
}

// With the simulator's default sensor errors (0.2 % dropped samples). The
// gait-phase sign decides each step on its own; occasional wrong signs
// remain and move one walk's figure by 10-25 deg, so the median of six
// walks is judged. 26 / 27 deg (handheld / calling, median of 16 walks) on
// the simulator before 2026-12-24; 35 / 34 on the corrected one (the
// accelerometer's 10 ms mean, as a phone's reads, costs half of that):
// docs/heading.md. The guard is that it stays far from chance (90 deg)
// and from Algorithm 1 as written (below).
TEST(HeadingEstimatorTest, PrincipalAxisFollowsTheWalkInHandAndAtTheEar) {
  for (CarryingMode mode : {CarryingMode::kHandheld, CarryingMode::kCalling}) {
    std::vector<double> per_walk;
    for (uint64_t seed = 1; seed <= 6; ++seed)
      per_walk.push_back(SimulatedHeadingRmseDeg(mode, HeadingSettings(), 0.002, seed));
    std::printf("%s: principal-axis walking heading RMSE per walk",
                std::string(CarryingModeName(mode)).c_str());
    for (double r : per_walk) std::printf(" %.1f", r);
    const double median = eval::ComputeErrorStats(per_walk).p50;
    std::printf(" deg, median %.1f\n", median);
    EXPECT_LT(median, 40.0) << CarryingModeName(mode);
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
