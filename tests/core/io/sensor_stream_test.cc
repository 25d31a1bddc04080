#include "core/io/sensor_stream.h"

#include "gtest/gtest.h"

namespace headway {
namespace {

constexpr int64_t kMs = 1'000'000;

ImuSample Accel(int64_t t_ms, double v) {
  ImuSample s;
  s.t_ns = t_ms * kMs;
  s.accel_mps2 = Eigen::Vector3d(v, 0, 9.81);
  s.has_accel = true;
  return s;
}
ImuSample Gyro(int64_t t_ms, double v) {
  ImuSample s;
  s.t_ns = t_ms * kMs;
  s.gyro_radps = Eigen::Vector3d(v, 0, 0);
  s.has_gyro = true;
  return s;
}
ImuSample Mag(int64_t t_ms, double v) {
  ImuSample s;
  s.t_ns = t_ms * kMs;
  s.mag_ut = Eigen::Vector3d(v, 0, 0);
  s.has_mag = true;
  return s;
}

std::vector<SensorEvent> Merge(std::vector<SensorEvent> in, MergerStats* stats = nullptr,
                               ImuMergerOptions options = {}) {
  ImuMerger m(std::make_unique<VectorSource>(std::move(in)), options);
  auto out = ReadAll(m);
  EXPECT_TRUE(out.ok());
  if (stats) *stats = m.stats();
  return *out;
}

TEST(ImuMergerTest, InterpolatesSlowerStreamsOntoTheAccelerometerClock) {
  // Accel at 0, 10, 20 ms; gyro at 5, 15, 25 ms (jittered, separate); mag at
  // 0 and 20 ms. Gyro at 10 ms is halfway between 1 and 3.
  auto out = Merge({Accel(0, 0), Mag(0, 10), Gyro(5, 1), Accel(10, 1), Gyro(15, 3), Accel(20, 2),
                    Mag(20, 30), Gyro(25, 5)});
  ASSERT_EQ(out.size(), 3u);
  const auto& s1 = std::get<ImuSample>(out[1]);
  EXPECT_EQ(s1.t_ns, 10 * kMs);
  ASSERT_TRUE(s1.has_gyro);
  EXPECT_NEAR(s1.gyro_radps.x(), 2.0, 1e-12);
  ASSERT_TRUE(s1.has_mag);
  EXPECT_NEAR(s1.mag_ut.x(), 20.0, 1e-12);
  // At 0 ms the gyro has only a later neighbour 5 ms away: held.
  const auto& s0 = std::get<ImuSample>(out[0]);
  ASSERT_TRUE(s0.has_gyro);
  EXPECT_NEAR(s0.gyro_radps.x(), 1.0, 1e-12);
}

TEST(ImuMergerTest, MissingSensorsAreMarkedAbsentNotZeroFilled) {
  MergerStats stats;
  auto out = Merge({Accel(0, 0), Accel(10, 0), Gyro(500, 1), Accel(510, 0)}, &stats);
  ASSERT_EQ(out.size(), 3u);
  EXPECT_FALSE(std::get<ImuSample>(out[0]).has_gyro);
  EXPECT_FALSE(std::get<ImuSample>(out[1]).has_gyro);
  EXPECT_TRUE(std::get<ImuSample>(out[2]).has_gyro);  // 10 ms hold
  EXPECT_EQ(stats.gyro_missing, 2);
  EXPECT_EQ(stats.mag_missing, 3);
}

TEST(ImuMergerTest, OutputIsTimeOrderedAndOutOfOrderSamplesAreCounted) {
  BeaconScan scan;
  scan.t_ns = 15 * kMs;
  MergerStats stats;
  auto out =
      Merge({Accel(0, 0), Accel(10, 0), Accel(10, 1), Accel(5, 2), scan, Accel(20, 0)}, &stats);
  ASSERT_EQ(out.size(), 4u);
  EXPECT_EQ(EventTimeNs(out[0]), 0);
  EXPECT_EQ(EventTimeNs(out[1]), 10 * kMs);
  EXPECT_TRUE(std::holds_alternative<BeaconScan>(out[2]));
  EXPECT_EQ(EventTimeNs(out[3]), 20 * kMs);
  EXPECT_EQ(stats.out_of_order_dropped, 2);
  EXPECT_EQ(stats.imu_out, 3);
}

TEST(ImuMergerTest, EventsOlderThanTheLookaheadAreDroppedAndCounted) {
  BeaconFix late;
  late.t_ns = 1 * kMs;
  MergerStats stats;
  ImuMergerOptions o;
  o.lookahead_ns = 50 * kMs;
  auto out = Merge({Accel(0, 0), Accel(100, 0), Accel(200, 0), late, Accel(300, 0)}, &stats, o);
  EXPECT_EQ(out.size(), 4u);
  EXPECT_EQ(stats.late_events_dropped, 1);
}

TEST(ImuMergerOptionsTest, IsValidExplainsItself) {
  ImuMergerOptions o;
  std::string error;
  EXPECT_TRUE(o.IsValid(&error));
  o.lookahead_ns = 0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("lookahead_ns"), std::string::npos);
}

}  // namespace
}  // namespace headway
