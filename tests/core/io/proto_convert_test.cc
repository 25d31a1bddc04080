// The packed IMU encoding: a lossless (to float) round trip, and clear
// errors for malformed batches.
#include "core/io/proto_convert.h"

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace headway::io {
namespace {

std::vector<ImuSample> Samples() {
  std::vector<ImuSample> s(4);
  for (int i = 0; i < 4; ++i) {
    s[i].t_ns = 1'700'000'000'000'000'000 + i * 10'000'000;
    s[i].has_accel = i != 2;
    s[i].accel_mps2 = Eigen::Vector3d(0.25 * i, -1, 9.75);
    s[i].has_gyro = i % 2 == 0;
    s[i].gyro_radps = Eigen::Vector3d(0.5, 0.125 * i, -0.5);
    s[i].has_mag = i >= 2;
    s[i].mag_ut = Eigen::Vector3d(20, -5, 40 + i);
  }
  s[3].t_ns = s[2].t_ns;  // a magnetometer reading at the same instant
  return s;
}

TEST(PackedImuTest, RoundTripsEverySensorAndTime) {
  const std::vector<ImuSample> in = Samples();
  v1::ImuBatch batch;
  PackSamples(in, batch.mutable_packed());
  std::vector<ImuSample> out;
  ASSERT_TRUE(SamplesFromProto(batch, &out).ok());
  ASSERT_EQ(out.size(), in.size());
  for (size_t i = 0; i < in.size(); ++i) {
    EXPECT_EQ(out[i].t_ns, in[i].t_ns);
    EXPECT_EQ(out[i].has_accel, in[i].has_accel);
    EXPECT_EQ(out[i].has_gyro, in[i].has_gyro);
    EXPECT_EQ(out[i].has_mag, in[i].has_mag);
    // Values are floats on the wire; these are exact in float.
    EXPECT_TRUE(!in[i].has_accel || out[i].accel_mps2 == in[i].accel_mps2) << i;
    EXPECT_TRUE(!in[i].has_gyro || out[i].gyro_radps == in[i].gyro_radps) << i;
    EXPECT_TRUE(!in[i].has_mag || out[i].mag_ut == in[i].mag_ut) << i;
  }
  // The same samples one message each decode to the same thing.
  v1::ImuBatch plain;
  for (const ImuSample& s : in) ToProto(s, plain.add_samples());
  std::vector<ImuSample> again;
  ASSERT_TRUE(SamplesFromProto(plain, &again).ok());
  ASSERT_EQ(again.size(), out.size());
  for (size_t i = 0; i < out.size(); ++i) EXPECT_EQ(again[i].mag_ut, out[i].mag_ut);
  // And the packed form is smaller (CPU, not bytes, is what it saves most).
  EXPECT_LT(batch.ByteSizeLong(), plain.ByteSizeLong());
}

TEST(PackedImuTest, MalformedBatchesAreRefusedWithTheReason) {
  v1::ImuBatch good;
  PackSamples(Samples(), good.mutable_packed());
  auto error = [](const v1::ImuBatch& b) {
    std::vector<ImuSample> out(1);
    const absl::Status st = SamplesFromProto(b, &out);
    EXPECT_EQ(out.size(), 1u) << "a refused batch appends nothing";
    return std::string(st.message());
  };
  v1::ImuBatch b = good;
  b.mutable_packed()->mutable_gyro_radps()->RemoveLast();
  EXPECT_EQ(error(b), "packed: 5 gyro_radps values for 2 samples with that sensor (3 each)");
  b = good;
  b.mutable_packed()->mutable_t_delta_ns()->RemoveLast();
  EXPECT_EQ(error(b), "packed: 3 t_delta_ns for 4 samples");
  b = good;
  (*b.mutable_packed()->mutable_sensors())[1] = 0;
  EXPECT_THAT(error(b), testing::HasSubstr("sensor byte 0"));
  b = good;
  b.mutable_packed()->set_t_delta_ns(2, INT64_MAX);  // the time would overflow
  EXPECT_EQ(error(b), "packed: t_delta_ns overflows int64 at sample 2");
  b = good;
  ToProto(Samples()[0], b.add_samples());
  EXPECT_EQ(error(b), "batch has both samples and packed samples");
}

}  // namespace
}  // namespace headway::io
