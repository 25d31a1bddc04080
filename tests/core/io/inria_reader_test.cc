#include "core/io/inria_reader.h"

#include <filesystem>

#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

std::string MakeSequence(const std::string& name) {
  const std::string dir = ScratchDir() + "/" + name;
  std::filesystem::create_directories(dir);
  WriteFile(dir + "/accelerometer.txt", "0.10 0.1 0.2 9.8\n0.15 0.1 0.2 9.7\n");
  WriteFile(dir + "/gyroscope.txt", "0.12 0.01 0.02 0.03 0.1 0.1 0.1\n");
  WriteFile(dir + "/magnetometer.txt",
            "0.11 46.0 -39.1 372.7 62.0 -54.0 412.0\n0.31 46.2 -39.3 372.9 62.0 -54.0 412.0\n");
  WriteFile(dir + "/rotation-vector.txt",
            "0.13 0.034749053 0.006381022 -0.38507512 0.9222087 0.17\n");
  WriteFile(dir + "/groundtruth.csv",
            "t,x_m,y_m,z_m,qw,qx,qy,qz,yaw_deg,valid\n"
            "0.100000,-0.0072,0.9124,1.0948,0.886354,0.044745,-0.005378,-0.460810,55.02,1\n"
            "0.116667,nan,nan,nan,nan,nan,nan,nan,nan,0\n");
  return dir;
}

TEST(InriaReaderTest, MergesTheFourFilesByTime) {
  const std::string dir = MakeSequence("Guillaume_Nexus5_NoDist_Texting");
  auto r = InriaReader::Open(dir);
  ASSERT_TRUE(r.ok()) << r.status();
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 6u);
  int64_t last = 0;
  for (const auto& e : *events) {
    EXPECT_GE(EventTimeNs(e), last);
    last = EventTimeNs(e);
  }
  EXPECT_TRUE(std::get<ImuSample>((*events)[0]).has_accel);  // 0.10
  EXPECT_TRUE(std::get<ImuSample>((*events)[1]).has_mag);    // 0.11, raw column
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[1]).mag_ut.z(), 372.7);
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[2]).gyro_radps.x(), 0.01);  // raw, not bias
  EXPECT_TRUE(std::holds_alternative<RotationVectorSample>((*events)[3]));
}

TEST(InriaReaderTest, GroundTruthMarksInvalidFrames) {
  const std::string dir = MakeSequence("Guillaume_Nexus5_Dist_Swinging");
  auto gt = ReadInriaGroundTruth(dir);
  ASSERT_TRUE(gt.ok()) << gt.status();
  ASSERT_EQ(gt->size(), 2u);
  EXPECT_TRUE((*gt)[0].has_attitude);
  EXPECT_NEAR((*gt)[0].position_m.y(), 0.9124, 1e-12);
  EXPECT_FALSE((*gt)[1].has_attitude);
  auto hard = ReadInriaAndroidHardIron(dir);
  ASSERT_TRUE(hard.ok());
  EXPECT_NEAR(hard->z(), 412.0, 1e-9);
}

TEST(InriaReaderTest, SequenceNamesGiveModeAndDisturbance) {
  auto a = ParseInriaSequenceName("Guillaume_Nexus5_Dist_Phoning");
  EXPECT_EQ(a.mode, CarryingMode::kCalling);
  EXPECT_TRUE(a.magnetic_disturbance);
  EXPECT_EQ(a.user, "Guillaume");
  EXPECT_EQ(ParseInriaSequenceName("Thibaud_Nexus5_NoDist_Texting").user, "Thibaud");
  auto b = ParseInriaSequenceName("Guillaume_Nexus5_NoDist_FrontPocket");
  EXPECT_EQ(b.mode, CarryingMode::kPocket);
  EXPECT_FALSE(b.magnetic_disturbance);
  EXPECT_EQ(ParseInriaSequenceName("Guillaume_Nexus5_NoDist_Swinging").mode,
            CarryingMode::kSwinging);
  EXPECT_EQ(ParseInriaSequenceName("Guillaume_Nexus5_NoDist_AR").mode, CarryingMode::kHandheld);
  EXPECT_TRUE(ParseInriaSequenceName("calib_mag_Nexus5_d1").is_calibration);
  EXPECT_EQ(ParseInriaSequenceName("calib_mag_Nexus5_d1").phone, "Nexus5");
  EXPECT_TRUE(ParseInriaSequenceName("Calib_Mag_Pixel2_d4").is_calibration);
  // Walkers, phones and repetitions this copy does not have.
  auto c = ParseInriaSequenceName("Jakob_Pixel2_Dist_Swinging_2");
  EXPECT_EQ(c.user, "Jakob");
  EXPECT_EQ(c.phone, "Pixel2");
  EXPECT_EQ(c.motion, "Swinging");
  EXPECT_TRUE(c.magnetic_disturbance);
  EXPECT_EQ(c.mode, CarryingMode::kSwinging);
  EXPECT_EQ(ParseInriaSequenceName("Jakob_Nexus5_NoDist_Calling").mode, CarryingMode::kCalling);
  EXPECT_EQ(ParseInriaSequenceName("Jakob_Nexus5_NoDist_Front_Pocket").mode, CarryingMode::kPocket);
  auto r = ParseInriaSequenceName("Jakob_Nexus5_NoDist_RunningHand");
  EXPECT_TRUE(r.running);
  EXPECT_EQ(r.mode, CarryingMode::kHandheld);
  EXPECT_EQ(ParseInriaSequenceName("Jakob_Nexus5_Dist_Walking").mode, CarryingMode::kUnknown);
  EXPECT_EQ(ParseInriaSequenceName("Jakob_Nexus5_Dist_Handbag").mode, CarryingMode::kUnknown);
  EXPECT_EQ(ParseInriaSequenceName("Jakob_Nexus5_Dist_PhoneInHand").mode, CarryingMode::kUnknown);
  EXPECT_EQ(ParseInriaSequenceName("Guillaume_Nexus5_NoDist_RunningPocket").mode,
            CarryingMode::kPocket);
  EXPECT_TRUE(ParseInriaSequenceName("Guillaume_Nexus5_NoDist_RunningPocket").running);
  EXPECT_EQ(ParseInriaSequenceName("Thibaud_Nexus5_NoDist_Texting").phone, "Nexus5");
}

TEST(InriaReaderTest, StartTimeIsReadFromRecordProperties) {
  const std::string dir = MakeSequence("Thibaud_Nexus5_NoDist_AR");
  EXPECT_EQ(ReadInriaStartTime(dir).status().code(), absl::StatusCode::kNotFound);  // no file
  WriteFile(dir + "/record.properties",
            "[Device]\nModel = Nexus 5\nStartTime = 1\n\n[Time]\nStartTime = 1464686691   "
            "6.5000000e-01\n");
  absl::StatusOr<double> t = ReadInriaStartTime(dir);
  ASSERT_TRUE(t.ok()) << t.status();
  EXPECT_DOUBLE_EQ(*t, 1464686691.65);  // [Time]'s, not [Device]'s
  WriteFile(dir + "/record.properties", "[Time]\nStartTime = 1464686691\n");
  ASSERT_TRUE(ReadInriaStartTime(dir).ok());
  EXPECT_DOUBLE_EQ(*ReadInriaStartTime(dir), 1464686691.0);
  WriteFile(dir + "/record.properties", "[Time]\nStart = 5\n");
  EXPECT_EQ(ReadInriaStartTime(dir).status().code(), absl::StatusCode::kNotFound);
  for (const char* bad : {"[Time]\nStartTime = soon\n", "[Time]\nStartTime = 5 12\n",
                          "[Time]\nStartTime = -5\n", "[Time]\nStartTime = 1 2 3\n"}) {
    WriteFile(dir + "/record.properties", bad);
    const absl::Status st = ReadInriaStartTime(dir).status();
    EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_NE(st.message().find("record.properties:2"), std::string::npos) << st.message();
  }
}

TEST(InriaReaderTest, MalformedFilesNameFileAndLine) {
  const std::string dir = MakeSequence("Guillaume_Nexus5_NoDist_AR");
  WriteFile(dir + "/gyroscope.txt", "0.12 0.01 0.02 0.03 0.1 0.1 0.1\n0.13 0.01 x 0.03\n");
  auto r = InriaReader::Open(dir);
  ASSERT_TRUE(r.ok());
  auto events = ReadAll(**r);
  ASSERT_FALSE(events.ok());
  EXPECT_NE(events.status().message().find("gyroscope.txt:2: expected time and 4 finite numbers"),
            std::string::npos)
      << events.status();
  WriteFile(dir + "/groundtruth.csv", "t,x\n");
  auto gt = ReadInriaGroundTruth(dir);
  ASSERT_FALSE(gt.ok());
  EXPECT_NE(gt.status().message().find("groundtruth.csv:1: expected header"), std::string::npos);
  EXPECT_EQ(InriaReader::Open(dir + "/missing").status().code(), absl::StatusCode::kNotFound);
}

TEST(InriaReaderTest, EveryRealSequenceParses) {
  HEADWAY_REQUIRE_DATA("inria-attitude", root);
  int sequences = 0;
  for (const auto& e : std::filesystem::directory_iterator(root)) {
    if (!e.is_directory()) continue;
    auto r = InriaReader::Open(e.path().string());
    ASSERT_TRUE(r.ok()) << r.status();
    ImuMerger merger(*std::move(r));
    auto events = ReadAll(merger);
    ASSERT_TRUE(events.ok()) << events.status();
    EXPECT_GT(merger.stats().imu_out, 5000) << e.path();
    EXPECT_EQ(merger.stats().out_of_order_dropped, 0) << e.path();
    const auto info = ParseInriaSequenceName(e.path().filename().string());
    if (!info.is_calibration) {
      auto gt = ReadInriaGroundTruth(e.path().string());
      ASSERT_TRUE(gt.ok()) << gt.status();
      EXPECT_GT(gt->size(), 1000u) << e.path();  // 120 s at 60 Hz in this copy
      EXPECT_NE(info.mode, CarryingMode::kUnknown) << e.path();
    }
    std::printf("%-40s %7lld IMU samples, gyro missing %lld, mag missing %lld\n",
                e.path().filename().c_str(), static_cast<long long>(merger.stats().imu_out),
                static_cast<long long>(merger.stats().gyro_missing),
                static_cast<long long>(merger.stats().mag_missing));
    ++sequences;
  }
  EXPECT_GT(sequences, 0);
}

}  // namespace
}  // namespace headway::io
