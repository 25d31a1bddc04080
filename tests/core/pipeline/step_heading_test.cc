#include "core/pipeline/step_heading.h"

#include <cmath>
#include <random>

#include "gtest/gtest.h"

namespace headway {
namespace {

// Device -> ENU attitude with the given yaw (heading clockwise from north).
Eigen::Quaterniond Yaw(double heading_rad) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(-heading_rad, Eigen::Vector3d::UnitZ()));
}

TEST(StepHeadingTest, HeadingOfAStepIsTheMeanYawTurnedToMapNorth) {
  StepHeading h{HeadingOptions()};
  EXPECT_FALSE(h.HasAttitude());
  for (double yaw : {0.2, 0.3, 0.4}) h.OnAttitude(Yaw(yaw));
  ASSERT_TRUE(h.HasAttitude());
  const StepHeading::Step s = h.OnStep(/*cycle=*/false, /*map_from_magnetic_rad=*/0.5);
  EXPECT_NEAR(s.base_rad, 0.8, 1e-9);
  EXPECT_FALSE(s.turning);  // the first step has nothing to turn from
  EXPECT_FALSE(h.HasAttitude());
}

TEST(StepHeadingTest, GaitCycleAveragesTheStepBefore) {
  StepHeading h{HeadingOptions()};
  h.OnAttitude(Yaw(0.3));
  h.OnStep(false, 0);
  h.OnAttitude(Yaw(-0.3));  // the phone swung to the other side
  EXPECT_NEAR(h.OnStep(/*cycle=*/true, 0).base_rad, 0.0, 1e-9);
  h.OnAttitude(Yaw(0.3));
  EXPECT_NEAR(h.OnStep(/*cycle=*/false, 0).base_rad, 0.3, 1e-9);
}

TEST(StepHeadingTest, TurnsByRotationOrByHeadingChange) {
  HeadingOptions o;
  StepHeading h(o);
  h.OnAttitude(Yaw(0));
  EXPECT_FALSE(h.OnStep(false, 0).turning);
  h.OnAttitude(Yaw(0));
  h.OnRotation(o.smoothing.turn_rotation_rad + 0.01);
  EXPECT_TRUE(h.OnStep(false, 0).turning);
  h.OnAttitude(Yaw(0));
  EXPECT_FALSE(h.OnStep(false, 0).turning);  // the rotation was reset
  h.OnAttitude(Yaw(o.smoothing.turn_heading_rad + 0.01));
  EXPECT_TRUE(h.OnStep(false, 0).turning);
}

TEST(StepHeadingTest, FeedbackIsOffByDefaultAndBoundedWhenOn) {
  filter::FilterEstimate fe;
  fe.heading_bias_rad = 2.0;
  fe.heading_std_rad = 0.1;
  StepHeading off{HeadingOptions()};
  EXPECT_FALSE(off.Feedback(fe, false).has_value());

  HeadingOptions o;
  o.feedback = true;
  StepHeading on(o);
  EXPECT_FALSE(on.Feedback(fe, /*turning=*/true).has_value());
  fe.heading_std_rad = o.max_heading_std_rad + 0.1;  // the cloud disagrees with itself
  EXPECT_FALSE(on.Feedback(fe, false).has_value());
  fe.heading_std_rad = 0.1;
  std::optional<double> shift = on.Feedback(fe, false);
  ASSERT_TRUE(shift.has_value());
  EXPECT_NEAR(*shift, o.max_feedback_rad, 1e-12);  // (1 - alpha) * 2 rad, clamped
  EXPECT_NEAR(on.correction_rad(), o.max_feedback_rad, 1e-12);
  fe.heading_bias_rad = -0.2;
  shift = on.Feedback(fe, false);
  ASSERT_TRUE(shift.has_value());
  EXPECT_NEAR(*shift, -(1 - o.smoothing.alpha) * 0.2, 1e-12);
}

TEST(StepHeadingTest, StateRoundTrips) {
  StepHeading a{HeadingOptions()};
  a.OnAttitude(Yaw(0.4));
  a.OnStep(false, 0);
  a.OnAttitude(Yaw(0.5));
  a.OnRotation(0.1);
  StateWriter w;
  a.SaveState(&w);
  StepHeading b{HeadingOptions()};
  StateReader r(w.bytes());
  b.LoadState(&r);
  ASSERT_FALSE(r.failed());
  EXPECT_TRUE(r.at_end());
  const StepHeading::Step sa = a.OnStep(true, 0), sb = b.OnStep(true, 0);
  EXPECT_EQ(sa.base_rad, sb.base_rad);
  EXPECT_EQ(sa.turning, sb.turning);
}

// The twist's yaw, whatever the tilt: -2 atan2(z, w) of the attitude, and 0
// for a half turn about a horizontal axis (no twist at all).
TEST(StepHeadingTest, TheYawOfATiltedAttitudeIsItsTwist) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n;
  for (int i = 0; i < 1000; ++i) {
    const Eigen::Quaterniond q = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
    StepHeading h{HeadingOptions()};
    h.OnAttitude(q);
    const double own = h.OnStep(/*cycle=*/false, /*map_from_magnetic_rad=*/0).own_rad;
    const double want = std::remainder(-2 * std::atan2(q.z(), q.w()), 2 * M_PI);
    EXPECT_NEAR(std::remainder(own - want, 2 * M_PI), 0, 1e-12) << i;
  }
  StepHeading h{HeadingOptions()};
  h.OnAttitude(Eigen::Quaterniond(0, 1, 0, 0));
  EXPECT_TRUE(h.HasAttitude());
  EXPECT_EQ(h.OnStep(false, 0).own_rad, 0);
}

}  // namespace
}  // namespace headway
