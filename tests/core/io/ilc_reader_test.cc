#include "core/io/ilc_reader.h"

#include <filesystem>

#include "absl/strings/str_cat.h"
#include "core/io/ilc_floor.h"
#include "core/io/log_source.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

// Lines as they appear in the competition's traces (see shared/data README).
constexpr char kSnippet[] =
    "#\tstartTime:1574559495255\n"
    "#\tSiteID:5dd3d7732a57a34356595932\tSiteName:x\tFloorId:y\tFloorName:F1\n"
    "#\tBrand:OPPO\tModel:PBCM10\tAndroidName:8.1.0\n"
    "1574559495260\tTYPE_DIST1\t19.397736\t8.242798\t-5.5732727\n"
    "1574559495263\tTYPE_WAYPOINT\t81.317215\t93.31349\n"
    "1574559495401\tTYPE_ACCELEROMETER\t-0.85562134\t1.8243561\t9.826508\t2\n"
    "1574559495401\tTYPE_MAGNETIC_FIELD\t29.78363\t6.427002\t-30.062866\t3\n"
    "1574559495401\tTYPE_GYROSCOPE\t-0.3919525\t-0.07966614\t0.09211731\t3\n"
    "1574559495401\tTYPE_ROTATION_VECTOR\t0.062149726\t0.0793645\t0.57060283\t3\n"
    "1574559495401\tTYPE_MAGNETIC_FIELD_UNCALIBRATED\t-18.037415\t-74.92523\t-322.41974\t-47."
    "821045\t-81.352234\t-292.35687\t3\n"
    "1574559495401\tTYPE_GYROSCOPE_UNCALIBRATED\t-0.3508911\t0.001739502\t0.057357788\t-0."
    "0015563965\t-6.2561035E-4\t-1.373291E-4\t3\n"
    "1574559495401\tTYPE_ACCELEROMETER_UNCALIBRATED\t-1.0758972\t2.0404358\t9.67807\t0.0\t0.0\t0."
    "0\t3\n"
    "1574559497191\tTYPE_WIFI\tFMI\ta8:0c:ca:03:9d:d7\t-49\t2422\t1574559495450\n"
    "1574559497191\tTYPE_WIFI\t\ta8:0c:ca:03:9d:d8\t-60\t5180\t1574559496000\n"
    "1574559497200\tTYPE_BEACON\t9195B3AD-A9D0-4500-85FF-9FB0F65A5201\t0\t0\t-56\t-93\t45.03\tE0:"
    "78:A3:3D:B5:D6\t1574559497200\n"
    "1574559497300\tTYPE_ACCELEROMETER\t-0.8\t1.8\t9.8\t2\n"
    "1574559495300\tTYPE_WAYPOINT\t80.0\t90.0\n"
    "#\tendTime:1574559526762\n";

TEST(IlcReaderTest, ParsesEveryDocumentedType) {
  const std::string p = WriteFile(ScratchDir() + "/t.txt", kSnippet);
  auto r = IlcReader::Open(p);
  ASSERT_TRUE(r.ok()) << r.status();
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  // accel, mag, rotation vector, raw gyro, wifi scan (2), beacon scan, accel.
  ASSERT_EQ(events->size(), 7u);
  const auto& acc = std::get<ImuSample>((*events)[0]);
  EXPECT_TRUE(acc.has_accel);
  EXPECT_EQ(acc.t_ns, 1574559495401LL * 1000000);
  EXPECT_DOUBLE_EQ(acc.accel_mps2.z(), 9.826508);
  // By default Android's calibrated magnetometer (what a phone app streams)
  // and the uncalibrated gyroscope.
  const auto& mag = std::get<ImuSample>((*events)[1]);
  ASSERT_TRUE(mag.has_mag);
  EXPECT_DOUBLE_EQ(mag.mag_ut.x(), 29.78363);
  const auto& rv = std::get<RotationVectorSample>((*events)[2]);
  EXPECT_NEAR(rv.device_to_enu.norm(), 1.0, 1e-9);
  const auto& gyro = std::get<ImuSample>((*events)[3]);
  ASSERT_TRUE(gyro.has_gyro);
  EXPECT_DOUBLE_EQ(gyro.gyro_radps.x(), -0.3508911);
  const auto& wifi = std::get<BeaconScan>((*events)[4]);
  ASSERT_EQ(wifi.observations.size(), 2u);
  EXPECT_EQ(wifi.observations[0].kind, BeaconKind::kWifi);
  EXPECT_EQ(wifi.observations[0].id, "a8:0c:ca:03:9d:d7");
  EXPECT_EQ(wifi.observations[1].t_ns, 1574559496000LL * 1000000);  // last-seen time
  const auto& ble = std::get<BeaconScan>((*events)[5]);
  ASSERT_EQ(ble.observations.size(), 1u);
  EXPECT_EQ(ble.observations[0].id, "9195B3AD-A9D0-4500-85FF-9FB0F65A5201:0:0@E0:78:A3:3D:B5:D6");
  EXPECT_DOUBLE_EQ(ble.observations[0].rssi_dbm, -93);
  EXPECT_DOUBLE_EQ(ble.observations[0].tx_power_dbm, -56);
  EXPECT_TRUE(std::get<ImuSample>((*events)[6]).has_accel);
  EXPECT_EQ((*r)->header().model, "PBCM10");
  EXPECT_EQ((*r)->header().start_time_ms, 1574559495255LL);
  EXPECT_EQ((*r)->stats().lines_by_type.at("TYPE_DIST1"), 1);
}

TEST(IlcReaderTest, OtherVariantsOnRequest) {
  const std::string p = WriteFile(ScratchDir() + "/t.txt", kSnippet);
  IlcReaderOptions opts;
  opts.uncalibrated_gyro = false;
  opts.uncalibrated_mag = true;
  auto r = IlcReader::Open(p, opts);
  ASSERT_TRUE(r.ok());
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok());
  // accel, calibrated gyro, rotation vector, raw mag, ...
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[1]).gyro_radps.x(), -0.3919525);
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[3]).mag_ut.x(), -18.037415);
}

// A phone that logs only one of a sensor's two streams is read from that
// one: without it the gyroscope (or magnetometer) would be silently missing
// and the AHRS would never start.
TEST(IlcReaderTest, ATraceWithOneStreamOfASensorIsReadFromIt) {
  const std::string p =
      WriteFile(ScratchDir() + "/t.txt",
                "1000\tTYPE_ACCELEROMETER\t0.1\t0.2\t9.8\t3\n"
                "1000\tTYPE_GYROSCOPE\t0.01\t0.02\t0.03\t3\n"
                "1000\tTYPE_MAGNETIC_FIELD_UNCALIBRATED\t20\t5\t-40\t1\t2\t3\t3\n");
  auto r = IlcReader::Open(p);  // the defaults prefer the other streams
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_FALSE((*r)->options().uncalibrated_gyro);
  EXPECT_TRUE((*r)->options().uncalibrated_mag);
  auto events = ReadAll(**r);
  ASSERT_TRUE(events.ok()) << events.status();
  ASSERT_EQ(events->size(), 3u);
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[1]).gyro_radps.z(), 0.03);
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*events)[2]).mag_ut.x(), 20);
  // The other way round: asked for the calibrated gyroscope and the raw
  // magnetometer of a trace that logs only the opposite streams.
  IlcReaderOptions other;
  other.uncalibrated_gyro = false;
  other.uncalibrated_mag = true;
  auto asked =
      IlcReader::Open(WriteFile(ScratchDir() + "/other.txt",
                                "1000\tTYPE_GYROSCOPE_UNCALIBRATED\t0.01\t0.02\t0.03\t0\t0\t0\t3\n"
                                "1000\tTYPE_MAGNETIC_FIELD\t20\t5\t-40\t3\n"),
                      other);
  ASSERT_TRUE(asked.ok());
  EXPECT_TRUE((*asked)->options().uncalibrated_gyro);
  EXPECT_FALSE((*asked)->options().uncalibrated_mag);
  // Both streams logged: the options decide, as before.
  auto both = IlcReader::Open(WriteFile(ScratchDir() + "/both.txt", kSnippet));
  ASSERT_TRUE(both.ok());
  EXPECT_TRUE((*both)->options().uncalibrated_gyro);
  EXPECT_FALSE((*both)->options().uncalibrated_mag);
}

// What `headway locate` and `replay` open: the format's defaults.
TEST(IlcReaderTest, ALogOpenedByFormatStreamsAndroidsCalibratedMagnetometer) {
  const std::string p = WriteFile(ScratchDir() + "/t.txt", kSnippet);
  std::string format = "ilc";
  auto src = OpenLog(&format, p);
  ASSERT_TRUE(src.ok()) << src.status();
  auto events = ReadAll(**src);
  ASSERT_TRUE(events.ok()) << events.status();
  int mags = 0;
  for (const SensorEvent& e : *events) {
    const auto* s = std::get_if<ImuSample>(&e);
    if (s == nullptr || !s->has_mag) continue;
    ++mags;
    EXPECT_DOUBLE_EQ(s->mag_ut.x(), 29.78363);  // not the raw -18.04 (-47.8 of hard iron)
  }
  EXPECT_EQ(mags, 1);
  // What `headway calib` fits.
  LogOptions raw;
  raw.raw_magnetometer = true;
  auto raw_src = OpenLog(&format, p, raw);
  ASSERT_TRUE(raw_src.ok()) << raw_src.status();
  auto raw_events = ReadAll(**raw_src);
  ASSERT_TRUE(raw_events.ok()) << raw_events.status();
  ASSERT_EQ(raw_events->size(), events->size());
  EXPECT_DOUBLE_EQ(std::get<ImuSample>((*raw_events)[2]).mag_ut.x(), -18.037415);
}

// `headway calib` fits the raw readings: a trace without them is an error,
// not a silent fit of Android's calibrated stream.
TEST(IlcReaderTest, ARawMagnetometerAskedOfATraceWithoutOneIsAnError) {
  const std::string p = WriteFile(ScratchDir() + "/calibrated_only.txt",
                                  "1000\tTYPE_ACCELEROMETER\t0.1\t0.2\t9.8\t3\n"
                                  "1000\tTYPE_GYROSCOPE\t0.01\t0.02\t0.03\t3\n"
                                  "1000\tTYPE_MAGNETIC_FIELD\t20\t5\t-40\t3\n");
  std::string format = "ilc";
  LogOptions raw;
  raw.raw_magnetometer = true;
  auto src = OpenLog(&format, p, raw);
  ASSERT_FALSE(src.ok());
  EXPECT_EQ(src.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(src.status().message()),
              ::testing::HasSubstr("calibrated_only.txt: the trace logs no "
                                   "TYPE_MAGNETIC_FIELD_UNCALIBRATED (only TYPE_MAGNETIC_FIELD)"));
  // Replaying it still streams the calibrated one, as a phone app would.
  EXPECT_TRUE(OpenLog(&format, p).ok());
}

// The streams are found however far into the file they first appear (up to
// the 4 MiB look-ahead), also across the reader's chunk boundaries.
TEST(IlcReaderTest, AStreamFirstLoggedLateIsStillFound) {
  std::string text;
  for (int i = 0; text.size() < (200u << 10); ++i)
    text += absl::StrCat(1000 + i, "\tTYPE_ACCELEROMETER\t0.1\t0.2\t9.8\t3\n");
  text += "5000000\tTYPE_GYROSCOPE\t0.01\t0.02\t0.03\t3\n";
  // The raw magnetometer's type name straddles the fourth chunk's end
  // (256 KiB): found only if the chunk's last partial line is kept.
  const std::string mag = "5000001\tTYPE_MAGNETIC_FIELD_UNCALIBRATED\t20\t5\t-40\t1\t2\t3\t3\n";
  const size_t chunk_end = 256u << 10, target = chunk_end - 20;  // the name starts 13 before
  while (text.size() + 100 < target) text += "5000000\tTYPE_ACCELEROMETER\t0.1\t0.2\t9.8\t3\n";
  // An undocumented type (counted, skipped) pads to the byte.
  text += "5000000\tTYPE_PAD\t" + std::string(target - text.size() - 18, 'x') + "\n";
  ASSERT_EQ(text.size(), target);
  text += mag;
  auto r = IlcReader::Open(WriteFile(ScratchDir() + "/late.txt", text));
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_FALSE((*r)->options().uncalibrated_gyro);  // only the calibrated one is logged
  EXPECT_TRUE((*r)->options().uncalibrated_mag);    // only the raw one is logged
}

TEST(IlcReaderTest, WaypointsAreSortedByTime) {
  const std::string p = WriteFile(ScratchDir() + "/t.txt", kSnippet);
  auto w = ReadIlcWaypoints(p);
  ASSERT_TRUE(w.ok()) << w.status();
  ASSERT_EQ(w->size(), 2u);
  EXPECT_LT((*w)[0].t_ns, (*w)[1].t_ns);
  EXPECT_DOUBLE_EQ((*w)[0].x_m, 81.317215);
  EXPECT_DOUBLE_EQ((*w)[1].x_m, 80.0);
}

TEST(IlcReaderTest, MalformedLinesNameFileAndLine) {
  const std::string dir = ScratchDir();
  const struct {
    const char* content;
    const char* expect;
  } cases[] = {
      {"1\tTYPE_ACCELEROMETER\t1\t2\n", ":1: TYPE_ACCELEROMETER: expected 3 finite numbers"},
      {"#\tx\nabc\tTYPE_GYROSCOPE\t1\t2\t3\n", ":2: bad timestamp 'abc'"},
      {"1\tTYPE_ACCELEROMETER\t1\tnan\t3\n", ":1: TYPE_ACCELEROMETER: expected 3 finite numbers"},
      {"1\tACCEL\t1\t2\t3\n", ":1: bad record type 'ACCEL'"},
      {"1\n", ":1: expected"},
      {"1\tTYPE_ROTATION_VECTOR\t1\t1\t1\t3\n", ":1: ROTATION_VECTOR: |(x,y,z)| > 1"},
  };
  int i = 0;
  for (const auto& c : cases) {
    const std::string p = WriteFile(dir + "/bad" + std::to_string(i++) + ".txt", c.content);
    auto r = IlcReader::Open(p);
    ASSERT_TRUE(r.ok());
    auto events = ReadAll(**r);
    ASSERT_FALSE(events.ok()) << c.content;
    EXPECT_EQ(events.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(events.status().message().find(p + c.expect), std::string::npos) << events.status();
  }
}

// georef.json is derived, not part of ILC's layout: without it the polygons
// are placed by ILC's own Web Mercator extent, where georef.json puts them.
TEST(IlcReaderTest, AFloorWithoutGeorefIsPlacedByItsMercatorExtent) {
  HEADWAY_REQUIRE_DATA("ilc2020", root);
  for (const char* name : {"F1", "F2"}) {
    const std::string src = root + "/site1/" + name;
    const std::string dir = ::headway::testing::ScratchDir() + "/site1/" + name;
    std::filesystem::create_directories(dir);
    for (const char* f : {"floor_info.json", "geojson_map.json", "floor_image.png"}) {
      std::filesystem::create_symlink(src + "/" + f, dir + "/" + f);
    }
    auto with = ReadIlcFloor(src);
    auto without = ReadIlcFloor(dir);
    ASSERT_TRUE(with.ok()) << with.status();
    ASSERT_TRUE(without.ok()) << without.status();
    EXPECT_EQ(with->georef, "georef.json");
    EXPECT_EQ(without->georef, "mercator-extent");
    EXPECT_TRUE(without->has_georef);
    EXPECT_EQ(without->name, with->name);  // "site1/F1", from the folders
    EXPECT_EQ(without->rotation_deg, 0);
    ASSERT_EQ(without->polygons_m.size(), with->polygons_m.size());
    double sq = 0, worst = 0;
    int64_t n = 0;
    for (size_t i = 0; i < with->polygons_m.size(); ++i) {
      ASSERT_EQ(without->polygons_m[i].size(), with->polygons_m[i].size());
      for (size_t k = 0; k < with->polygons_m[i].size(); ++k) {
        const double d = (without->polygons_m[i][k] - with->polygons_m[i][k]).norm();
        sq += d * d;
        worst = std::max(worst, d);
        ++n;
      }
    }
    std::printf("%s: Mercator extent vs georef.json, vertex RMS %.3f m, max %.3f m\n", name,
                std::sqrt(sq / n), worst);
    // The two fits differ by the README's 0.3-0.4 % north-south stretch over
    // a ~176 m floor, and georef.json's own 0.15 m residual.
    EXPECT_LT(std::sqrt(sq / n), 0.5);
    EXPECT_LT(worst, 1.0);
    EXPECT_TRUE(FloorMapFromIlc(*without).ok());
  }
}

TEST(IlcReaderTest, EveryRealTraceAndFloorParses) {
  HEADWAY_REQUIRE_DATA("ilc2020", root);
  int traces = 0, floors = 0;
  int64_t imu = 0, waypoints = 0;
  for (const auto& e : std::filesystem::recursive_directory_iterator(root)) {
    if (e.path().filename() == "floor_info.json") {
      auto floor = ReadIlcFloor(e.path().parent_path().string());
      ASSERT_TRUE(floor.ok()) << floor.status();
      EXPECT_TRUE(floor->has_georef);
      EXPECT_GT(floor->polygons_m.size(), 100u);
      EXPECT_NEAR(floor->metres_per_pixel(), 0.30, 0.01);
      ++floors;
    }
    if (e.path().extension() != ".txt" || e.path().parent_path().filename() != "path_data_files")
      continue;
    auto r = IlcReader::Open(e.path().string());
    ASSERT_TRUE(r.ok()) << r.status();
    ImuMerger merger(*std::move(r));
    auto events = ReadAll(merger);
    ASSERT_TRUE(events.ok()) << events.status();
    EXPECT_EQ(merger.stats().gyro_missing, 0) << e.path();
    EXPECT_EQ(merger.stats().mag_missing, 0) << e.path();
    auto w = ReadIlcWaypoints(e.path().string());
    ASSERT_TRUE(w.ok()) << w.status();
    EXPECT_GE(w->size(), 2u);
    imu += merger.stats().imu_out;
    waypoints += static_cast<int64_t>(w->size());
    ++traces;
  }
  std::printf("ILC: %d floors, %d traces, %lld merged IMU samples, %lld waypoints\n", floors,
              traces, static_cast<long long>(imu), static_cast<long long>(waypoints));
  EXPECT_GT(floors, 0);
  EXPECT_GT(traces, 0);
}

}  // namespace
}  // namespace headway::io
