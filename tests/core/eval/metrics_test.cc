#include "core/eval/metrics.h"

#include "core/geometry.h"
#include "gtest/gtest.h"

namespace headway::eval {
namespace {

TEST(MetricsTest, PercentilesInterpolateBetweenOrderStatistics) {
  const ErrorStats s = ComputeErrorStats({4, 1, 3, 2, 5});
  EXPECT_EQ(s.n, 5);
  EXPECT_DOUBLE_EQ(s.p50, 3);
  EXPECT_DOUBLE_EQ(s.p75, 4);
  EXPECT_DOUBLE_EQ(s.p95, 4.8);
  EXPECT_DOUBLE_EQ(s.p67, 1 + 0.67 * 4);
  EXPECT_DOUBLE_EQ(s.max, 5);
  EXPECT_DOUBLE_EQ(s.mean, 3);
  EXPECT_EQ(ComputeErrorStats({}).n, 0);
}

TEST(MetricsTest, WrappedRmseTreats359And1DegreesAsTwoApart) {
  const double d = kPi / 180;
  EXPECT_NEAR(WrappedRmse({359 * d - 1 * d}), 2 * d, 1e-12);
  EXPECT_NEAR(WrappedRmse({3 * d, -4 * d}), std::sqrt(12.5) * d, 1e-12);
}

TEST(MetricsTest, EstimatesAreInterpolatedAtTruthTimesNeverExtrapolated) {
  const std::vector<TrackPoint> track = {{0, 0, 0}, {10, 10, 0}, {20, 10, 10}};
  const std::vector<TrackPoint> truth = {{-5, 0, 0}, {5, 5, 1}, {15, 10, 5}, {25, 0, 0}};
  const std::vector<double> e = PositionErrorsAtTruth(track, truth);
  ASSERT_EQ(e.size(), 2u);
  EXPECT_DOUBLE_EQ(e[0], 1.0);
  EXPECT_DOUBLE_EQ(e[1], 0.0);
}

TEST(MetricsTest, StepCountAccuracy) {
  EXPECT_DOUBLE_EQ((StepCountResult{99, 100}).accuracy(), 0.99);
  EXPECT_DOUBLE_EQ((StepCountResult{101, 100}).accuracy(), 0.99);
  EXPECT_DOUBLE_EQ((StepCountResult{300, 100}).accuracy(), 0.0);
}

TEST(MetricsTest, AttitudeSlerpRespectsGaps) {
  const std::vector<int64_t> t = {0, 100, 1000};
  const std::vector<Eigen::Quaterniond> q = {
      Eigen::Quaterniond::Identity(),
      Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ())),
      Eigen::Quaterniond::Identity()};
  auto mid = InterpolateAttitude(t, q, 50, 200);
  ASSERT_TRUE(mid);
  EXPECT_NEAR(mid->angularDistance(q[0]), 0.1, 1e-9);
  EXPECT_FALSE(InterpolateAttitude(t, q, 500, 200));
  EXPECT_FALSE(InterpolateAttitude(t, q, 2000, 200));
}

}  // namespace
}  // namespace headway::eval
