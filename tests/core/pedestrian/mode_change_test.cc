#include "core/pedestrian/mode_change.h"

#include "core/geometry.h"
#include "gtest/gtest.h"

namespace headway {
namespace {

constexpr double kDeg = kPi / 180;

TEST(ModeChangeDetectorTest, ConfirmsAfterConsecutiveWindowsAndIgnoresBlips) {
  ModeChangeDetector d(2);
  EXPECT_FALSE(d.Update(CarryingMode::kHandheld));
  EXPECT_EQ(d.Update(CarryingMode::kHandheld), CarryingMode::kHandheld);
  EXPECT_FALSE(d.Update(CarryingMode::kPocket));  // a single blip
  EXPECT_FALSE(d.Update(CarryingMode::kHandheld));
  EXPECT_FALSE(d.Update(CarryingMode::kCalling));
  EXPECT_EQ(d.Update(CarryingMode::kCalling), CarryingMode::kCalling);
  EXPECT_EQ(d.mode(), CarryingMode::kCalling);
}

TEST(ModeChangeOffsetTest, Eq14UsesTheThreeSteadiestHeadingsBeforeAndTwoAfter) {
  ModeChangeOffset m;
  // Before: 10, 12, 11 deg and an outlier 40 deg; after the change the phone
  // reports 100 and 102 deg (a 90 deg offset in the pocket).
  for (double h : {10.0, 40.0, 12.0, 11.0}) m.OnStepHeading(h * kDeg);
  m.OnModeChange();
  EXPECT_FALSE(m.TakeOffset());
  m.OnStepHeading(100 * kDeg);
  EXPECT_FALSE(m.TakeOffset());
  m.OnStepHeading(102 * kDeg);
  auto off = m.TakeOffset();
  ASSERT_TRUE(off);
  EXPECT_NEAR(*off / kDeg, 101.0 - 11.0, 1e-6);
  EXPECT_FALSE(m.TakeOffset());  // once
}

TEST(ModeChangeOffsetTest, WrapsAroundNorth) {
  ModeChangeOffset m;
  for (double h : {358.0, 359.0, 1.0, 30.0}) m.OnStepHeading(h * kDeg);
  m.OnModeChange();
  m.OnStepHeading(-175 * kDeg);
  m.OnStepHeading(-173 * kDeg);
  auto off = m.TakeOffset();
  ASSERT_TRUE(off);
  // Before: mean of 358, 359, 1 = -0.667 deg (30 is the outlier); after
  // -174 deg: offset -173.33 deg, across the +-180 wrap.
  EXPECT_NEAR(*off / kDeg, -174.0 + 2.0 / 3.0, 0.01);
}

TEST(ModeChangeOffsetTest, NoOffsetWithoutHistory) {
  ModeChangeOffset m;
  m.OnStepHeading(0.1);
  m.OnModeChange();
  m.OnStepHeading(1.0);
  m.OnStepHeading(1.1);
  EXPECT_FALSE(m.TakeOffset());
}

}  // namespace
}  // namespace headway
