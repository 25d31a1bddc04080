#include "core/pedestrian/step_length.h"

#include "core/sim/simulator.h"
#include "gtest/gtest.h"

namespace headway {
namespace {

// One simulated walk: detected steps and the true distance walked.
KnownWalk Walk(uint64_t seed, double duration_s, double alpha_scale) {
  sim::SimOptions o;
  o.seed = seed;
  o.duration_s = duration_s;
  o.modes = {{0, CarryingMode::kHandheld}};
  o.alpha_m_per_hz *= alpha_scale;  // a walker with longer strides
  o.walker_param_spread = 0;
  KnownWalk w;
  ImuMerger merger(std::make_unique<sim::SimulatorSource>(o));
  StepDetector detector;
  SensorEvent e;
  while (*merger.Next(&e)) {
    if (const auto* s = std::get_if<ImuSample>(&e)) {
      if (auto step = detector.Update(*s)) w.steps.push_back(*step);
    }
  }
  sim::Simulator sim(o);
  sim::SimEvent ev;
  while (sim.Next(&ev)) {
    if (const auto* t = std::get_if<StepTruth>(&ev)) w.distance_m += t->length_m;
  }
  return w;
}

double Estimate(const StepLengthModel& m, const KnownWalk& w) {
  double d = 0;
  for (const DetectedStep& s : w.steps) d += m.Length(s);
  return d;
}

TEST(StepLengthTest, DefaultModelMeasuresADefaultWalkerWithinTenPercent) {
  const KnownWalk w = Walk(31, 120, 1.0);
  const double est = Estimate(StepLengthModel(), w);
  std::printf("default walker: true %.1f m, eq. (10) %.1f m\n", w.distance_m, est);
  EXPECT_NEAR(est / w.distance_m, 1.0, 0.10);
  double weinberg = 0;
  for (const DetectedStep& s : w.steps) weinberg += WeinbergModel().Length(s);
  std::printf("                Weinberg %.1f m\n", weinberg);
  EXPECT_NEAR(weinberg / w.distance_m, 1.0, 0.15);
}

TEST(StepLengthTest, PerUserFitFromKnownWalksRemovesTheBias) {
  // A long-striding walker: the default model underestimates; three known
  // walks fix it for a fourth, unseen walk.
  std::vector<KnownWalk> known = {Walk(41, 60, 1.3), Walk(42, 60, 1.3), Walk(43, 60, 1.3)};
  const KnownWalk test = Walk(44, 120, 1.3);
  auto fit = FitStepLengthModel(known);
  ASSERT_TRUE(fit.ok()) << fit.status();
  const double before = Estimate(StepLengthModel(), test) / test.distance_m - 1;
  const double after = Estimate(*fit, test) / test.distance_m - 1;
  std::printf("long strides: distance error default %+.1f %%, fitted %+.1f %%\n", 100 * before,
              100 * after);
  EXPECT_LT(std::abs(after), std::abs(before) / 2);
  EXPECT_LT(std::abs(after), 0.05);
}

TEST(StepLengthTest, FitRejectsBadWalks) {
  EXPECT_FALSE(FitStepLengthModel({}).ok());
  KnownWalk w;
  w.distance_m = 10;
  EXPECT_FALSE(FitStepLengthModel({w}).ok());
}

}  // namespace
}  // namespace headway
