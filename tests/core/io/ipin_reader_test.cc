#include "core/io/ipin_reader.h"

#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

// A hand-made logfile in the GetSensorData app's format.
constexpr char kLog[] =
    "% LogFile created by the 'GetSensorData' App for Android.\n"
    "% Accelerometer data: "
    "\t'ACCE;AppTimestamp(s);SensorTimestamp(s);Acc_X(m/s^2);Acc_Y(m/s^2);Acc_Z(m/"
    "s^2);Accuracy(integer)'\n"
    "\n"
    "ACCE;0.012;12345.678;0.1;0.2;9.8;3\n"
    "GYRO;0.013;22345.679;0.01;0.02;0.03;3\n"
    "MAGN;0.015;12345.680;20.5;-3.25;-40.0;3\n"
    "ACCE;0.022;12345.688;0.1;0.2;9.7;3\n"
    "PRES;0.030;12345.690;1013.25;0\n"
    "AHRS;0.031;12345.691;1.0;2.0;30.0;0.01;0.02;0.25;0\n"
    "LIGH;0.032;12345.692;120.0;0\n"
    "BLE4;0.040;iBeacon;E0:78:A3:3D:B5:D6;-71;-59;1;7;9195B3AD-A9D0-4500-85FF-9FB0F65A5201\n"
    "BLE4;0.041;3;9;-80\n"
    "WIFI;0.050;12345.700;eduroam;00:11:22:33:44:55;2412;-65\n"
    "WIFI;0.051;12345.701;old;00:11:22:33:44:66;-70\n"
    "POSI;0.060;1;40.31320000;-3.48360000;0;0\n"
    "POSI;0.055;0;40.31310000;-3.48350000;0;0\n";

TEST(IpinReaderTest, TellsLogfilesFromOtherTextFiles) {
  const std::string dir = ScratchDir();
  EXPECT_TRUE(LooksLikeIpinLogfile(WriteFile(dir + "/log.txt", kLog)));
  EXPECT_FALSE(LooksLikeIpinLogfile(WriteFile(dir + "/MISSING.txt", "Trial 02 is missing.\n")));
  EXPECT_FALSE(LooksLikeIpinLogfile(dir + "/absent.txt"));
}

TEST(IpinReaderTest, ParsesEachRecordType) {
  const std::string p = WriteFile(ScratchDir() + "/log.txt", kLog);
  auto r = IpinReader::Open(p);
  ASSERT_TRUE(r.ok()) << r.status();
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 10u);
  const auto& a0 = std::get<ImuSample>((*events)[0]);
  const auto& a1 = std::get<ImuSample>((*events)[3]);
  // Sensor timestamps keep their spacing and move onto the app clock.
  EXPECT_EQ(a0.t_ns, 12'000'000);
  EXPECT_EQ(a1.t_ns - a0.t_ns, 10'000'000);
  EXPECT_TRUE(std::get<ImuSample>((*events)[1]).has_gyro);
  EXPECT_EQ(std::get<ImuSample>((*events)[1]).t_ns, 13'000'000);
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[2]).mag_ut.y(), -3.25);
  EXPECT_DOUBLE_EQ(std::get<PressureSample>((*events)[4]).pressure_hpa, 1013.25);
  EXPECT_NEAR(std::get<RotationVectorSample>((*events)[5]).device_to_enu.z(), 0.25, 1e-3);
  const auto& ib = std::get<BeaconScan>((*events)[6]).observations[0];
  EXPECT_EQ(ib.id, "9195B3AD-A9D0-4500-85FF-9FB0F65A5201:1:7");
  EXPECT_DOUBLE_EQ(ib.rssi_dbm, -71);
  EXPECT_DOUBLE_EQ(ib.tx_power_dbm, -59);
  EXPECT_EQ(std::get<BeaconScan>((*events)[7]).observations[0].id, "3:9");
  EXPECT_DOUBLE_EQ(std::get<BeaconScan>((*events)[8]).observations[0].rssi_dbm, -65);
  EXPECT_DOUBLE_EQ(std::get<BeaconScan>((*events)[9]).observations[0].rssi_dbm, -70);
  EXPECT_EQ((*r)->stats().lines_by_type.at("LIGH"), 1);
  EXPECT_EQ((*r)->stats().comment_lines, 2);
}

TEST(IpinReaderTest, TheLinesOfOneWifiScanAreOneScan) {
  // The app writes a scan's access points one per line with the scan's
  // AppTimestamp; BLE advertisements are one line each.
  const std::string p = WriteFile(ScratchDir() + "/log.txt",
                                  "WIFI;1.000;100.000;a;00:00:00:00:00:01;2412;-60\n"
                                  "WIFI;1.000;100.001;b;00:00:00:00:00:02;2437;-70\n"
                                  "ACCE;1.010;100.010;0.1;0.2;9.8;3\n"
                                  "WIFI;5.000;104.000;a;00:00:00:00:00:01;2412;-62\n"
                                  "BLE4;5.100;iBeacon;MAC;-80;-59;1;2;U\n"
                                  "WIFI;9.000;108.000;a;00:00:00:00:00:01;2412;-61\n"
                                  "WIFI;9.000;108.000;c;00:00:00:00:00:03;5200;-75\n");
  auto r = IpinReader::Open(p);
  ASSERT_TRUE(r.ok()) << r.status();
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 5u);
  const auto& first = std::get<BeaconScan>((*events)[0]);
  ASSERT_EQ(first.observations.size(), 2u);
  EXPECT_EQ(first.observations[1].id, "00:00:00:00:00:02");
  EXPECT_TRUE(std::holds_alternative<ImuSample>((*events)[1]));
  EXPECT_EQ(std::get<BeaconScan>((*events)[2]).observations.size(), 1u);
  EXPECT_EQ(std::get<BeaconScan>((*events)[3]).observations[0].kind, BeaconKind::kBle);
  const auto& last = std::get<BeaconScan>((*events)[4]);  // flushed at the end of the file
  EXPECT_EQ(last.t_ns, 9'000'000'000);
  EXPECT_EQ(last.observations.size(), 2u);
}

TEST(IpinReaderTest, LandmarksSortedByTime) {
  const std::string p = WriteFile(ScratchDir() + "/log.txt", kLog);
  auto m = ReadIpinLandmarks(p);
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->size(), 2u);
  EXPECT_EQ((*m)[0].counter, 0);
  EXPECT_DOUBLE_EQ((*m)[1].lat_deg, 40.3132);
}

// The competition's annex writes POSI without the Counter field.
TEST(IpinReaderTest, LandmarksWithoutTheCounterField) {
  const std::string p = WriteFile(ScratchDir() + "/log.txt",
                                  "POSI;61.4;49.461316;11.110964;0;100\n"
                                  "POSI;75.2;49.461400;11.111000;-1;100\n");
  auto m = ReadIpinLandmarks(p);
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->size(), 2u);
  EXPECT_EQ((*m)[0].counter, 1);
  EXPECT_EQ((*m)[1].counter, 2);
  EXPECT_EQ((*m)[1].floor, -1);
  EXPECT_DOUBLE_EQ((*m)[1].lon_deg, 11.111);
  EXPECT_EQ((*m)[1].t_ns, 75'200'000'000);
  // Five fields are neither form.
  const std::string bad = WriteFile(ScratchDir() + "/bad.txt", "POSI;61.4;49.46;11.11;0\n");
  EXPECT_FALSE(ReadIpinLandmarks(bad).ok());
}

TEST(IpinReaderTest, MalformedLinesNameFileAndLine) {
  const std::string dir = ScratchDir();
  const struct {
    const char* content;
    const char* expect;
  } cases[] = {
      {"ACCE;0.1;0.1;1;2\n", ":1: ACCE: expected x;y;z"},
      {"% c\nGYRO;x;0.1;1;2;3;0\n", ":2: GYRO: bad AppTimestamp/SensorTimestamp"},
      {"PRES;0.1;0.1;-5;0\n", ":1: PRES: expected mbar > 0"},
      {"BLE4;0.1;iBeacon;MAC;loud;-59;1;2;U\n", ":1: BLE4 iBeacon: expected rssi;power"},
      {"acce;0.1;0.1;1;2;3\n", ":1: bad record type 'acce'"},
  };
  int i = 0;
  for (const auto& c : cases) {
    const std::string p = WriteFile(dir + "/bad" + std::to_string(i++) + ".txt", c.content);
    auto r = IpinReader::Open(p);
    ASSERT_TRUE(r.ok());
    auto events = ReadAll(**r);
    ASSERT_FALSE(events.ok()) << c.content;
    EXPECT_NE(events.status().message().find(p + c.expect), std::string::npos) << events.status();
  }
  const std::string p = WriteFile(dir + "/posi.txt", "POSI;0.1;0;95.0;0;0;0\n");
  auto m = ReadIpinLandmarks(p);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find(p + ":1: POSI"), std::string::npos);
}

}  // namespace
}  // namespace headway::io
