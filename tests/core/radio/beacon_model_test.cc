#include "core/radio/beacon_model.h"

#include <cmath>
#include <random>

#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::radio {
namespace {

// Readings of transmitters "t<k>" placed at sites[place[k]], heard along a
// walk on floor 0 that passes all of them (slant ranges to other floors,
// 3.5 m each), with log-normal shadowing.
std::vector<BeaconReading> Survey(const std::vector<BeaconSite>& sites,
                                  const std::vector<int>& place, const std::vector<int>& count,
                                  uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> shadow(0, 4);
  std::uniform_real_distribution<double> x(-5, 45), y(-5, 25);
  std::vector<BeaconReading> out;
  for (size_t k = 0; k < place.size(); ++k) {
    const double p0 = -60 - 3.0 * k, n = 2.0 + 0.3 * k;
    for (int i = 0; i < count[k]; ++i) {
      const Eigen::Vector2d at(x(rng), y(rng));
      const double dz = 3.5 * sites[place[k]].floor;  // the walker on floor 0
      const double d = std::max(1.0, std::hypot((at - sites[place[k]].xy_m).norm(), dz));
      out.push_back({"t" + std::to_string(k), at, p0 - 10 * n * std::log10(d) + shadow(rng), 0});
    }
  }
  return out;
}

TEST(BeaconModelTest, PairsTransmittersWithTheSitesTheirReadingsFitAndCalibratesThem) {
  const std::vector<BeaconSite> sites = {
      {"A", {0, 0}, 0}, {"B", {40, 0}, 0}, {"C", {20, 20}, 0}, {"D", {40, 20}, -1}};
  // t0 at C, t1 at A, t2 at D; t3 heard too rarely to pair.
  const std::vector<BeaconReading> readings = Survey(sites, {2, 0, 3, 1}, {400, 300, 40, 5}, 1);
  const std::vector<FittedBeacon> fitted = FitBeacons(readings, sites);
  ASSERT_EQ(fitted.size(), 3u);  // sorted by site
  EXPECT_EQ(fitted[0].site, "A");
  EXPECT_EQ(fitted[0].beacon.id, "t1");
  EXPECT_EQ(fitted[1].site, "C");
  EXPECT_EQ(fitted[1].beacon.id, "t0");
  EXPECT_EQ(fitted[2].site, "D");
  EXPECT_EQ(fitted[2].beacon.id, "t2");
  EXPECT_EQ(fitted[2].beacon.floor, -1);
  EXPECT_TRUE(fitted[1].beacon.xy_m.isApprox(Eigen::Vector2d(20, 20)));
  // The model comes back within the shadowing's reach.
  EXPECT_NEAR(fitted[1].beacon.tx_power_dbm, -60, 2.5);
  EXPECT_NEAR(fitted[1].beacon.path_loss_exponent, 2.0, 0.3);
  EXPECT_NEAR(fitted[0].beacon.tx_power_dbm, -63, 3);
  EXPECT_NEAR(fitted[0].beacon.path_loss_exponent, 2.3, 0.35);
  EXPECT_NEAR(fitted[1].rms_db, 4, 0.6);
  EXPECT_EQ(fitted[1].readings, 400);
}

// A beacon in the basement heard from the floor above and on its own: at
// slant ranges (3.5 m per floor) the model comes back; taken as horizontal
// distances it does not fit as well.
TEST(BeaconModelTest, ReadingsFromAnotherFloorAreAtSlantRange) {
  const std::vector<BeaconSite> sites = {{"A", {20, 10}, -2}};
  std::mt19937_64 rng(7);
  std::normal_distribution<double> shadow(0, 2);
  std::uniform_real_distribution<double> x(-5, 45), y(-5, 25);
  std::vector<BeaconReading> readings;
  for (int i = 0; i < 600; ++i) {
    const int floor = i % 3 == 0 ? -2 : 0;
    const Eigen::Vector2d at(x(rng), y(rng));
    const double dz = 3.5 * (floor + 2);
    const double d = std::max(1.0, std::hypot((at - sites[0].xy_m).norm(), dz));
    readings.push_back({"t0", at, -62 - 10 * 2.5 * std::log10(d) + shadow(rng), floor});
  }
  const std::vector<FittedBeacon> slant = FitBeacons(readings, sites);
  ASSERT_EQ(slant.size(), 1u);
  EXPECT_NEAR(slant[0].beacon.tx_power_dbm, -62, 1.5);
  EXPECT_NEAR(slant[0].beacon.path_loss_exponent, 2.5, 0.15);
  EXPECT_NEAR(slant[0].rms_db, 2, 0.3);
  BeaconModelSettings flat;
  flat.floor_height_m = 0;
  const std::vector<FittedBeacon> horizontal = FitBeacons(readings, sites, flat);
  ASSERT_EQ(horizontal.size(), 1u);
  EXPECT_GT(horizontal[0].rms_db, slant[0].rms_db + 0.5);
}

TEST(BeaconModelTest, AStrayTransmitterTakesNoSiteFromABeacon) {
  // Three sites, three beacons heard often, and a phone heard 25 times at
  // random strengths: the phone explains nothing and stays unpaired, also
  // when the beacons outnumber the sites.
  const std::vector<BeaconSite> sites = {{"A", {0, 0}, 0}, {"B", {40, 0}, 0}, {"C", {20, 20}, 0}};
  std::vector<BeaconReading> readings = Survey(sites, {0, 1, 2}, {700, 700, 700}, 2);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> rssi(-100, -60), x(-5, 45), y(-5, 25);
  for (int i = 0; i < 25; ++i) readings.push_back({"phone", {x(rng), y(rng)}, rssi(rng)});
  std::vector<FittedBeacon> fitted = FitBeacons(readings, sites);
  ASSERT_EQ(fitted.size(), 3u);
  for (size_t k = 0; k < 3; ++k) EXPECT_EQ(fitted[k].beacon.id, "t" + std::to_string(k));
  // Two sites for the three beacons: the two it places are right.
  fitted = FitBeacons(readings, {sites[0], sites[2]});
  ASSERT_EQ(fitted.size(), 2u);
  EXPECT_EQ(fitted[0].beacon.id, "t0");
  EXPECT_EQ(fitted[1].beacon.id, "t2");
}

TEST(BeaconModelTest, ExponentsStayWithinTheirBounds) {
  // Readings that fall too slowly with distance (n = 1.2) get the lowest
  // exponent allowed; readings that rise with it (a beacon behind the
  // walker's body all along) explain nothing and place no beacon.
  const std::vector<BeaconSite> sites = {{"A", {0, 0}, 0}};
  std::vector<BeaconReading> slow, rising;
  for (int i = 1; i <= 30; ++i) {
    const Eigen::Vector2d at(static_cast<double>(i), 0);
    slow.push_back({"t", at, -60 - 12 * std::log10(static_cast<double>(i))});
    rising.push_back({"t", at, -90.0 + i});
  }
  const std::vector<FittedBeacon> fitted = FitBeacons(slow, sites);
  ASSERT_EQ(fitted.size(), 1u);
  EXPECT_DOUBLE_EQ(fitted[0].beacon.path_loss_exponent, BeaconModelSettings().min_exponent);
  EXPECT_TRUE(FitBeacons(rising, sites).empty());
  BeaconModelSettings bad;
  bad.min_readings = 1;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_TRUE(FitBeacons(slow, sites, bad).empty());
  EXPECT_TRUE(BeaconModelSettings().IsValid(&error));
}

TEST(BeaconModelTest, ReadsIpinBeaconSitesAndNamesBadLines) {
  const std::string dir = ::headway::testing::ScratchDir();
  const map::LocalTangentPlane frame(49.4611, 11.1111);
  const std::string good = ::headway::testing::WriteFile(
      dir + "/BLE_Locations.csv",
      "bleID,Lat,Lon,floor\n\"BLE1\",49.4612,11.1111,00\n\"BLE2\",49.4611,11.1112,-2\n");
  auto sites = ReadIpinBeaconSites(good, frame);
  ASSERT_TRUE(sites.ok()) << sites.status();
  ASSERT_EQ(sites->size(), 2u);
  EXPECT_EQ((*sites)[0].name, "BLE1");
  EXPECT_NEAR((*sites)[0].xy_m.y(), 11.12, 0.01);  // 0.0001 deg north
  EXPECT_NEAR((*sites)[1].xy_m.x(), 7.25, 0.01);   // 0.0001 deg east at 49.46 N
  EXPECT_EQ((*sites)[1].floor, -2);
  const struct {
    const char* content;
    const char* expect;
  } cases[] = {
      {"id;lat;lon\n", ":1: expected the header"},
      {"bleID,Lat,Lon,floor\nBLE1,91,11,0\n", ":2: expected bleID,Lat,Lon,floor"},
      {"bleID,Lat,Lon,floor\nBLE1,49.4,eleven,0\n", ":2: expected bleID"},
      {"bleID,Lat,Lon,floor\nBLE1,49.4,11.1\n", ":2: expected bleID"},
  };
  int i = 0;
  for (const auto& c : cases) {
    const std::string p =
        ::headway::testing::WriteFile(dir + "/bad" + std::to_string(i++) + ".csv", c.content);
    auto r = ReadIpinBeaconSites(p, frame);
    ASSERT_FALSE(r.ok()) << c.content;
    EXPECT_NE(r.status().message().find(p + c.expect), std::string::npos) << r.status();
  }
}

}  // namespace
}  // namespace headway::radio
