#include "core/filter/baselines.h"

#include <cmath>

#include "core/geometry.h"
#include "gtest/gtest.h"

namespace headway::filter {
namespace {

StepInput Step(double heading_rad, double length_m = 0.7) {
  StepInput s;
  s.length_m = length_m;
  s.heading_rad = heading_rad;
  s.frequency_hz = 1.8;
  return s;
}

TEST(PdrTest, DeadReckonsEquationSeven) {
  Pdr f;
  f.Initialize({Eigen::Vector2d(1, 2), 0.5});
  for (int k = 0; k < 10; ++k) f.OnStep(Step(kPi / 2));  // east
  for (int k = 0; k < 5; ++k) f.OnStep(Step(0));         // north
  const FilterEstimate e = f.Estimate();
  EXPECT_NEAR(e.xy_m.x(), 1 + 7.0, 1e-9);
  EXPECT_NEAR(e.xy_m.y(), 2 + 3.5, 1e-9);
  EXPECT_GT(e.radius95_m, e.radius67_m);
  // A mode change corrects the steps since it.
  ModeChange mc;
  mc.offset_rad = kPi / 2;
  mc.since_change = {{0.7, kPi / 2, kPi / 2}};  // this step went east, was north
  f.OnModeChange(mc);
  EXPECT_NEAR(f.Estimate().xy_m.x(), 8.0 - 0.7, 1e-9);
  EXPECT_NEAR(f.Estimate().xy_m.y(), 5.5 + 0.7, 1e-9);
}

TEST(KfTest, FixPullsTheEstimateAndShrinksTheUncertainty) {
  Kf f{KfSettings()};
  f.Initialize({Eigen::Vector2d(0, 0), 1.0});
  for (int k = 0; k < 20; ++k) f.OnStep(Step(0));
  const FilterEstimate before = f.Estimate();
  EXPECT_NEAR(before.xy_m.y(), 14.0, 1e-9);
  BeaconFix fix;
  fix.x_m = 2;
  fix.y_m = 14;
  fix.accuracy_m = 1;
  f.OnFix(fix);
  const FilterEstimate after = f.Estimate();
  EXPECT_GT(after.xy_m.x(), 0.5);
  EXPECT_LT(after.xy_m.x(), 2.0);
  EXPECT_LT(after.radius67_m, before.radius67_m);
}

TEST(OpfTest, WallsKillAndRecover) {
  map::FloorMap m;
  m.walls = {{{0, 0}, {30, 0}}, {{0, 2}, {30, 2}}};
  const MapContext map(m);
  Opf f(&map, OpfSettings());
  f.Initialize({Eigen::Vector2d(5, 1), 0.2});
  for (int k = 0; k < 3; ++k) f.OnStep(Step(kPi / 2));
  EXPECT_NEAR(f.Estimate().xy_m.x(), 5 + 2.1, 0.5);
  for (int k = 0; k < 6; ++k) f.OnStep(Step(0));  // into the wall
  EXPECT_GT(f.counters().wall_deaths, 0);
  EXPECT_GT(f.counters().recoveries, 0);
  // A recovery re-seeds across walls (the estimate may be in the wrong
  // room): the particles beyond the corridor's wall are the ones that live
  // on. Re-seeded within the walls, they died every few steps and the
  // estimate stayed in the corridor.
  EXPECT_GT(f.Estimate().xy_m.y(), 2.5);
  StateWriter w;
  f.SaveState(&w);
  Opf g(&map, OpfSettings());
  StateReader r(w.bytes());
  g.LoadState(&r);
  ASSERT_FALSE(r.failed());
  f.OnStep(Step(kPi / 2));
  g.OnStep(Step(kPi / 2));
  EXPECT_EQ(f.Estimate().xy_m, g.Estimate().xy_m);
}

}  // namespace
}  // namespace headway::filter
