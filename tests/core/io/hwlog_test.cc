#include "core/io/hwlog.h"

#include <fstream>

#include "core/io/proto_convert.h"
#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;

std::string WriteSampleLog(const std::string& path) {
  v1::LogHeader header;
  header.set_created_by("test");
  header.set_device_model("phone");
  auto w = HwlogWriter::Create(path, header);
  EXPECT_TRUE(w.ok()) << w.status();
  v1::LogRecord rec;
  for (int b = 0; b < 3; ++b) {
    rec.Clear();
    rec.mutable_imu()->set_seq(b + 1);
    for (int i = 0; i < 4; ++i) {
      ImuSample s;
      s.t_ns = (b * 4 + i) * 10'000'000LL;
      s.accel_mps2 = Eigen::Vector3d(0.1 * i, 0.2, 9.81);
      s.has_accel = true;
      s.has_gyro = i % 2 == 0;
      s.gyro_radps = Eigen::Vector3d(0.01, 0.02, 0.03);
      ToProto(s, rec.mutable_imu()->add_samples());
    }
    EXPECT_TRUE((*w)->Write(rec).ok());
  }
  rec.Clear();
  BeaconScan scan{120'000'000, {{120'000'000, "b1", BeaconKind::kBle, -70, -59}}};
  ToProto(scan, rec.mutable_beacon_scan());
  EXPECT_TRUE((*w)->Write(rec).ok());
  rec.Clear();
  PoseTruth p;
  p.t_ns = 5;
  p.position_m = {1, 2, 3};
  p.mode = CarryingMode::kPocket;
  ToProto(p, rec.mutable_pose_truth());
  EXPECT_TRUE((*w)->Write(rec).ok());
  rec.Clear();
  ToProto(StepTruth{7, 0.7, 1.8}, rec.mutable_step_truth());
  EXPECT_TRUE((*w)->Write(rec).ok());
  EXPECT_TRUE((*w)->Close().ok());
  return path;
}

TEST(HwlogTest, RoundTripsSensorsAndTruth) {
  const std::string p = WriteSampleLog(ScratchDir() + "/a.hwlog");
  auto src = HwlogSource::Open(p);
  ASSERT_TRUE(src.ok()) << src.status();
  EXPECT_EQ((*src)->header().format_version(), kHwlogFormatVersion);
  EXPECT_EQ((*src)->header().device_model(), "phone");
  auto events = ReadAll(**src);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 13u);
  const auto& s5 = std::get<ImuSample>((*events)[5]);
  EXPECT_EQ(s5.t_ns, 50'000'000);
  EXPECT_TRUE(s5.has_accel);
  EXPECT_FALSE(s5.has_gyro);  // absence survives the round trip
  EXPECT_FALSE(s5.has_mag);
  EXPECT_NEAR(s5.accel_mps2.x(), 0.1, 1e-6);
  const auto& scan = std::get<BeaconScan>((*events)[12]);
  ASSERT_EQ(scan.observations.size(), 1u);
  EXPECT_EQ(scan.observations[0].id, "b1");
  auto truth = ReadHwlogTruth(p);
  ASSERT_TRUE(truth.ok());
  ASSERT_EQ(truth->poses.size(), 1u);
  EXPECT_EQ(truth->poses[0].mode, CarryingMode::kPocket);
  ASSERT_EQ(truth->steps.size(), 1u);
  EXPECT_DOUBLE_EQ(truth->steps[0].length_m, 0.7);
}

TEST(HwlogTest, RejectsBadMagicVersionAndTruncation) {
  const std::string dir = ScratchDir();
  {
    std::ofstream(dir + "/bad.hwlog") << "not a log at all";
    auto r = HwlogReader::Open(dir + "/bad.hwlog");
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.status().message().find("bad magic"), std::string::npos);
  }
  const std::string good = WriteSampleLog(dir + "/good.hwlog");
  std::ifstream in(good, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  // Cut in the middle of the last record.
  std::ofstream(dir + "/cut.hwlog", std::ios::binary) << bytes.substr(0, bytes.size() - 3);
  auto src = HwlogSource::Open(dir + "/cut.hwlog");
  ASSERT_TRUE(src.ok());
  auto truth = ReadHwlogTruth(dir + "/cut.hwlog");
  ASSERT_FALSE(truth.ok());
  EXPECT_NE(truth.status().message().find("cut.hwlog: record 6"), std::string::npos)
      << truth.status();
  // A future format version is refused with a clear message.
  std::string v2 = bytes;
  v1::LogHeader h;
  h.set_format_version(2);
  const std::string hb = h.SerializeAsString();
  std::string patched(kHwlogMagic, sizeof kHwlogMagic);
  patched += static_cast<char>(hb.size());
  patched += hb;
  std::ofstream(dir + "/v2.hwlog", std::ios::binary) << patched;
  auto r2 = HwlogReader::Open(dir + "/v2.hwlog");
  ASSERT_FALSE(r2.ok());
  EXPECT_NE(r2.status().message().find("unsupported format_version 2"), std::string::npos);
}

TEST(HwlogTest, OversizedLengthPrefixIsRefusedWithoutAllocating) {
  const std::string dir = ScratchDir();
  v1::LogHeader h;
  h.set_format_version(1);
  const std::string hb = h.SerializeAsString();
  std::string bytes(kHwlogMagic, sizeof kHwlogMagic);
  bytes += static_cast<char>(hb.size());
  bytes += hb;
  bytes += std::string("\xff\xff\xff\xff\x0f", 5);  // 4 GiB length
  std::ofstream(dir + "/huge.hwlog", std::ios::binary) << bytes;
  auto r = HwlogReader::Open(dir + "/huge.hwlog");
  ASSERT_TRUE(r.ok()) << r.status();
  v1::LogRecord rec;
  auto got = (*r)->Next(&rec);
  ASSERT_FALSE(got.ok());
  EXPECT_NE(got.status().message().find("exceeds"), std::string::npos) << got.status();
}

}  // namespace
}  // namespace headway::io
