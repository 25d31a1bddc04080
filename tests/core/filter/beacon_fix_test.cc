#include "core/filter/beacon_fix.h"

#include <cmath>

#include "gtest/gtest.h"

namespace headway::filter {
namespace {

std::vector<map::MapBeacon> Square() {
  std::vector<map::MapBeacon> b;
  int k = 0;
  for (const auto& p : {Eigen::Vector2d(0, 0), Eigen::Vector2d(20, 0), Eigen::Vector2d(20, 20),
                        Eigen::Vector2d(0, 20)}) {
    b.push_back({"b" + std::to_string(k++), p, 0, -59, 2.0});
  }
  return b;
}

// The RSSI the log-distance model gives at distance d.
double Rssi(const map::MapBeacon& b, const Eigen::Vector2d& at) {
  return b.tx_power_dbm - 10 * b.path_loss_exponent * std::log10((at - b.xy_m).norm());
}

BeaconScan ScanAt(const std::vector<map::MapBeacon>& beacons, const Eigen::Vector2d& at) {
  BeaconScan scan;
  scan.t_ns = 5;
  for (const auto& b : beacons)
    scan.observations.push_back({5, b.id, BeaconKind::kBle, Rssi(b, at), 0});
  return scan;
}

TEST(BeaconFixTest, ExactRangesGiveTheTruePosition) {
  const auto beacons = Square();
  for (const Eigen::Vector2d& at : {Eigen::Vector2d(5, 7), Eigen::Vector2d(15, 3)}) {
    const std::optional<BeaconFix> fix = FixFromScan(ScanAt(beacons, at), beacons, 0);
    ASSERT_TRUE(fix.has_value());
    EXPECT_NEAR(fix->x_m, at.x(), 0.05);
    EXPECT_NEAR(fix->y_m, at.y(), 0.05);
    EXPECT_GE(fix->accuracy_m, 1.0);  // the floor
    EXPECT_EQ(fix->t_ns, 5);
  }
}

TEST(BeaconFixTest, LeastSquaresBeatsTheCentroidOutsideTheHull) {
  const auto beacons = Square();
  const Eigen::Vector2d at(26, 10);  // east of the beacons
  const std::optional<BeaconFix> fix = FixFromScan(ScanAt(beacons, at), beacons, 0);
  ASSERT_TRUE(fix.has_value());
  EXPECT_LT((Eigen::Vector2d(fix->x_m, fix->y_m) - at).norm(), 0.5);
  // The weighted centroid cannot leave the hull (x <= 20).
  BeaconScan two = ScanAt(beacons, at);
  two.observations.resize(2);
  const std::optional<BeaconFix> centroid = FixFromScan(two, beacons, 0);
  ASSERT_TRUE(centroid.has_value());
  EXPECT_LE(centroid->x_m, 20.0);
}

// Beacons two floors below the walker (7 m at the default 3.5 m per floor)
// heard through the slab: their ranges are slant ranges.
TEST(BeaconFixTest, BeaconsOnAnotherFloorGiveSlantRanges) {
  std::vector<map::MapBeacon> beacons = Square();
  for (map::MapBeacon& b : beacons) b.floor = -2;
  const Eigen::Vector2d at(5, 7);
  BeaconScan scan;
  scan.t_ns = 5;
  for (const map::MapBeacon& b : beacons) {
    const double slant = std::hypot((at - b.xy_m).norm(), 7.0);
    scan.observations.push_back({5, b.id, BeaconKind::kBle,
                                 b.tx_power_dbm - 10 * b.path_loss_exponent * std::log10(slant),
                                 0});
  }
  const std::optional<BeaconFix> fix = FixFromScan(scan, beacons, 0);
  ASSERT_TRUE(fix.has_value());
  EXPECT_NEAR(fix->x_m, at.x(), 0.05);
  EXPECT_NEAR(fix->y_m, at.y(), 0.05);
  EXPECT_EQ(fix->floor, 0);  // the walker's floor, not the beacons'
  // Taken as horizontal, the same ranges put the walker elsewhere.
  BeaconFixSettings flat;
  flat.floor_height_m = 0;
  const std::optional<BeaconFix> horizontal = FixFromScan(scan, beacons, 0, flat);
  ASSERT_TRUE(horizontal.has_value());
  EXPECT_GT((Eigen::Vector2d(horizontal->x_m, horizontal->y_m) - at).norm(), 1.0);
}

// With wide shadowing (10 dB: d's error exceeds d) a beacon heard as if
// straight below must not come out surer than the same reading on its own
// floor (its error was d there, below sigma_d).
TEST(BeaconFixTest, ABeaconOnAnotherFloorIsNeverSurerThanOnItsOwn) {
  const std::vector<map::MapBeacon> beacons = {{"below", {0, 0}, -1, -59, 2.0}};
  BeaconScan scan;
  scan.observations.push_back({5, "below", BeaconKind::kBle, -59 - 20 * std::log10(3.0), 0});
  BeaconFixSettings s;
  s.shadowing_db = 10;
  const std::optional<BeaconFix> own = FixFromScan(scan, beacons, -1, s);
  const std::optional<BeaconFix> above = FixFromScan(scan, beacons, 0, s);
  ASSERT_TRUE(own.has_value());
  ASSERT_TRUE(above.has_value());
  EXPECT_NEAR(own->accuracy_m, 3.0, 1e-9);
  EXPECT_GT(above->accuracy_m, own->accuracy_m);
}

// Two beacons, so the weighted centroid: one on the walker's floor 5 m
// away, one two floors down heard as if straight below (d 6 m < the 7 m
// between the floors). The basement beacon places the walker within 6 m of
// it, not on it, so it must not outweigh the near one.
TEST(BeaconFixTest, ABeaconHeardStraightBelowDoesNotPullTheCentroidOntoItself) {
  const std::vector<map::MapBeacon> beacons = {{"near", {0, 0}, 0, -59, 2.0},
                                               {"below", {20, 0}, -2, -59, 2.0}};
  BeaconScan scan;
  scan.observations.push_back({5, "near", BeaconKind::kBle, -59 - 20 * std::log10(5.0), 0});
  scan.observations.push_back({5, "below", BeaconKind::kBle, -59 - 20 * std::log10(6.0), 0});
  const std::optional<BeaconFix> fix = FixFromScan(scan, beacons, 0);
  ASSERT_TRUE(fix.has_value());
  EXPECT_LT(fix->x_m, 10.0);                // nearer the beacon on this floor
  EXPECT_NEAR(fix->accuracy_m, 5.0, 1e-9);  // the near beacon's range
  // On the basement beacon's floor the same readings are a 6 m and a
  // 5 m range, and the two weigh alike.
  const std::optional<BeaconFix> basement = FixFromScan(scan, beacons, -2);
  ASSERT_TRUE(basement.has_value());
  EXPECT_EQ(basement->floor, -2);
  EXPECT_NEAR(basement->accuracy_m, 5.0, 1e-9);
}

TEST(BeaconFixTest, UnknownBeaconsAndBadValuesGiveNoFix) {
  const auto beacons = Square();
  BeaconScan scan;
  scan.observations.push_back({0, "not-on-the-map", BeaconKind::kBle, -60, 0});
  scan.observations.push_back({0, "b0", BeaconKind::kBle, NAN, 0});
  EXPECT_FALSE(FixFromScan(scan, beacons, 0).has_value());
  EXPECT_FALSE(FixFromScan(BeaconScan{}, beacons, 0).has_value());
  BeaconFixSettings bad;
  bad.floor_height_m = -1;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("floor_height_m"), std::string::npos);
}

}  // namespace
}  // namespace headway::filter
