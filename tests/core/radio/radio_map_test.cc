#include "core/radio/radio_map.h"
#include "core/radio/survey.h"

#include <algorithm>
#include <cmath>
#include <random>

#include <fstream>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "headway/v1/radio.pb.h"
#include "tests/test_util.h"

namespace headway::radio {
namespace {

constexpr int64_t kSecond = 1'000'000'000;

// A 60 x 40 m floor with an access point every 15 m; RSSI falls off with
// log distance, with seeded shadowing noise.
class Venue {
 public:
  explicit Venue(uint64_t seed) : rng_(seed) {
    for (double x = 0; x <= 60; x += 15)
      for (double y = 0; y <= 40; y += 15) aps_.emplace_back(x, y);
  }
  // `bias_db`: a per-access-point offset of the whole walk (another phone,
  // another day), or none.
  BeaconScan Scan(const Eigen::Vector2d& at, int64_t t_ns, double noise_db = 2,
                  const std::vector<double>* bias_db = nullptr) {
    std::normal_distribution<double> noise(0, noise_db);
    BeaconScan scan;
    scan.t_ns = t_ns;
    for (size_t i = 0; i < aps_.size(); ++i) {
      const double d = std::max(1.0, (aps_[i] - at).norm());
      const double rssi =
          -40 - 25 * std::log10(d) + noise(rng_) + (bias_db != nullptr ? (*bias_db)[i] : 0);
      if (rssi < -95) continue;  // not heard
      BeaconObservation o;
      o.t_ns = t_ns;
      o.id = absl::StrCat("ap", i);
      o.kind = BeaconKind::kWifi;
      o.rssi_dbm = rssi;
      scan.observations.push_back(o);
    }
    return scan;
  }
  // A walk's offsets: each access point's N(0, sigma_db), seeded.
  std::vector<double> WalkBias(double sigma_db) {
    std::normal_distribution<double> n(0, sigma_db);
    std::vector<double> bias(aps_.size());
    for (double& b : bias) b = n(rng_);
    return bias;
  }

 private:
  std::mt19937_64 rng_;
  std::vector<Eigen::Vector2d> aps_;
};

TEST(RadioMapTest, LocatesScansInADenselySurveyedFloor) {
  Venue venue(1);
  RadioMap map;
  for (double x = 0; x <= 60; x += 1)
    for (double y = 0; y <= 40; y += 1) map.Add(venue.Scan({x, y}, 0), {x, y}, 0);
  EXPECT_EQ(map.access_points(), 15u);
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> ux(2, 58), uy(2, 38);
  std::vector<double> err;
  int honest = 0;
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector2d at(ux(rng), uy(rng));
    std::optional<BeaconFix> fix = map.Locate(venue.Scan(at, 0));
    ASSERT_TRUE(fix.has_value());
    err.push_back((Eigen::Vector2d(fix->x_m, fix->y_m) - at).norm());
    EXPECT_GE(fix->accuracy_m, RadioMapSettings().min_accuracy_m);
    honest += err.back() <= 2 * fix->accuracy_m;
  }
  std::sort(err.begin(), err.end());
  EXPECT_LT(err[err.size() / 2], 2.0);  // median
  EXPECT_GT(honest, 150);               // the stated radius is not overconfident
}

// The same venue through the per-access-point path-loss estimator: a
// sparse survey (every 4 m) is enough, since the model fills in between.
TEST(RadioMapTest, ThePathLossEstimatorLocatesScansFromASparseSurvey) {
  Venue venue(1);
  RadioMapSettings settings;
  settings.estimator = "pathloss";
  RadioMap map(settings);
  for (double x = 0; x <= 60; x += 4)
    for (double y = 0; y <= 40; y += 4) map.Add(venue.Scan({x, y}, 0), {x, y}, 0);
  map.Prepare();
  EXPECT_EQ(map.modelled_access_points(), 15u);
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> ux(2, 58), uy(2, 38);
  std::vector<double> err;
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector2d at(ux(rng), uy(rng));
    std::optional<BeaconFix> fix = map.Locate(venue.Scan(at, 0));
    ASSERT_TRUE(fix.has_value());
    err.push_back((Eigen::Vector2d(fix->x_m, fix->y_m) - at).norm());
    EXPECT_GE(fix->accuracy_m, settings.min_accuracy_m);
  }
  std::sort(err.begin(), err.end());
  EXPECT_LT(err[err.size() / 2], 2.0);  // median
  // Unprepared, the same map falls back to the nearest fingerprints.
  RadioMap raw(settings);
  raw.Add(venue.Scan({10, 10}, 0), {10, 10}, 0);
  EXPECT_EQ(raw.modelled_access_points(), 0u);
  EXPECT_TRUE(raw.Locate(venue.Scan({10, 10}, 0)).has_value());
}

TEST(RadioMapTest, StaleEntriesAreNotTakenForNewOnes) {
  Venue venue(3);
  RadioMap map;
  for (double x = 0; x <= 60; x += 2) map.Add(venue.Scan({x, 20}, 100 * kSecond), {x, 20}, 0);
  const size_t prints = map.size();
  // A survey scan whose entries were all last seen 10 s before it adds nothing.
  BeaconScan cached = venue.Scan({30, 20}, 100 * kSecond);
  cached.t_ns += 10 * kSecond;
  map.Add(cached, {30, 20}, 0);
  EXPECT_EQ(map.size(), prints);
  // Nor does it locate anything.
  EXPECT_FALSE(map.Locate(cached).has_value());
  // The same scan, fresh, does.
  cached.t_ns -= 10 * kSecond;
  EXPECT_TRUE(map.Locate(cached).has_value());
  // Entries without a time (a client that does not send it) count as fresh;
  // times that far apart do not overflow.
  BeaconScan untimed = venue.Scan({30, 20}, 100 * kSecond);
  for (BeaconObservation& o : untimed.observations) o.t_ns = 0;
  EXPECT_TRUE(map.Locate(untimed).has_value());
  for (BeaconObservation& o : untimed.observations) o.t_ns = INT64_MIN;
  untimed.t_ns = INT64_MAX;
  EXPECT_FALSE(map.Locate(untimed).has_value());
}

TEST(RadioMapTest, TooFewSharedAccessPointsGiveNoFix) {
  Venue venue(4);
  RadioMap map;
  map.Add(venue.Scan({30, 20}, 0), {30, 20}, 0);
  BeaconScan strangers;
  strangers.t_ns = 0;
  for (int i = 0; i < 10; ++i) {
    BeaconObservation o;
    o.id = absl::StrCat("elsewhere", i);
    o.rssi_dbm = -60;
    strangers.observations.push_back(o);
  }
  EXPECT_FALSE(map.Locate(strangers).has_value());
  EXPECT_FALSE(RadioMap().Locate(venue.Scan({30, 20}, 0)).has_value());  // an empty map
}

TEST(RadioMapTest, TheFloorIsTheOneMostWeightIsOn) {
  Venue venue(5);
  RadioMap map;
  for (double x = 0; x <= 60; x += 1) {
    map.Add(venue.Scan({x, 10}, 0), {x, 10}, 0);
    // Floor 1 hears the same access points 20 dB weaker.
    BeaconScan upstairs = venue.Scan({x, 10}, 0);
    for (BeaconObservation& o : upstairs.observations) o.rssi_dbm -= 20;
    map.Add(upstairs, {x, 10}, 1);
  }
  BeaconScan q = venue.Scan({20, 10}, 0);
  EXPECT_EQ(map.Locate(q)->floor, 0);
  for (BeaconObservation& o : q.observations) o.rssi_dbm -= 20;
  EXPECT_EQ(map.Locate(q)->floor, 1);
}

TEST(RadioMapTest, SurveyScansArePlacedAlongTheWalk) {
  const std::vector<SurveyPoint> walk = {
      {0, {0, 0}}, {10 * kSecond, {10, 0}}, {20 * kSecond, {10, 5}}};
  EXPECT_FALSE(PlaceAt(walk, -1).has_value());
  EXPECT_FALSE(PlaceAt(walk, 21 * kSecond).has_value());
  EXPECT_TRUE(PlaceAt(walk, 0)->isApprox(Eigen::Vector2d(0, 0)));
  EXPECT_TRUE(PlaceAt(walk, 5 * kSecond)->isApprox(Eigen::Vector2d(5, 0)));
  EXPECT_TRUE(PlaceAt(walk, 16 * kSecond)->isApprox(Eigen::Vector2d(10, 3)));
  EXPECT_TRUE(PlaceAt(walk, 20 * kSecond)->isApprox(Eigen::Vector2d(10, 5)));
}

TEST(RadioMapTest, SurveyScansTakeTheFloorOfTheNearerSurveyedPoint) {
  // Down the stairs between a point on floor 0 and one on floor -1.
  Survey survey;
  survey.walk = {{0, {0, 0}, 0}, {10 * kSecond, {10, 0}, -1}};
  for (int64_t t : {2 * kSecond, 8 * kSecond, 12 * kSecond}) {
    BeaconScan scan;
    scan.t_ns = t;
    for (int ap = 0; ap < 3; ++ap) {
      BeaconObservation o;
      o.id = "ap" + std::to_string(ap);
      o.kind = BeaconKind::kWifi;
      o.rssi_dbm = -50 - 10 * ap - static_cast<double>(t / kSecond);
      scan.observations.push_back(o);
    }
    survey.scans.push_back(scan);
  }
  RadioMap map;
  AddSurvey(survey, 0, &map);
  ASSERT_EQ(map.size(), 2u);  // the scan after the walk's end is not placed
  BeaconScan q = survey.scans[0];
  EXPECT_EQ(map.Locate(q)->floor, 0);
  q = survey.scans[1];
  EXPECT_EQ(map.Locate(q)->floor, -1);
}

TEST(RadioMapTest, TheFileRoundTripsAndDamagedFilesAreRefused) {
  Venue venue(6);
  RadioMap map;
  for (double x = 0; x <= 60; x += 3) map.Add(venue.Scan({x, 15}, 0), {x, 15}, 2);
  const std::string dir = testing::ScratchDir();
  const std::string path = dir + "/f.radio";
  ASSERT_TRUE(map.Save(path, "f").ok());
  absl::StatusOr<RadioMap> back = RadioMap::Load(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->size(), map.size());
  EXPECT_EQ(back->access_points(), map.access_points());
  for (double x : {5.0, 31.0, 52.0}) {
    const BeaconScan q = venue.Scan({x, 15}, 0);
    const std::optional<BeaconFix> a = map.Locate(q), b = back->Locate(q);
    ASSERT_TRUE(a && b);
    EXPECT_EQ(a->x_m, b->x_m);
    EXPECT_EQ(a->y_m, b->y_m);
    EXPECT_EQ(b->floor, 2);
  }
  auto write = [&](const v1::RadioMapFile& f) {
    std::ofstream(path, std::ios::binary | std::ios::trunc) << f.SerializeAsString();
  };
  auto refused = [&](const char* expect) {
    absl::StatusOr<RadioMap> r = RadioMap::Load(path);
    ASSERT_FALSE(r.ok()) << expect;
    EXPECT_NE(r.status().message().find(expect), std::string::npos) << r.status();
    EXPECT_NE(r.status().message().find(path), std::string::npos) << r.status();
  };
  v1::RadioMapFile f;
  f.set_format_version(1);
  f.add_access_points("a");
  v1::RadioPrint* p = f.add_prints();
  p->add_access_point(1);  // out of range
  p->add_rssi_dbm(-50);
  write(f);
  refused("index out of range");
  p->set_access_point(0, 0);
  p->set_rssi_dbm(0, 1e30f);
  write(f);
  refused("not a plausible dBm");
  p->set_rssi_dbm(0, -50);
  p->set_x_m(1e300);
  write(f);
  refused("not in map metres");
  p->set_x_m(0);
  f.add_prints();  // a print without readings
  write(f);
  refused("needs 1 to");
  f.mutable_prints()->RemoveLast();
  for (double scale : {0.5, -1.0, std::nan(""), 1e9}) {
    f.set_accuracy_scale(scale);
    write(f);
    refused("accuracy_scale");
  }
  f.set_accuracy_scale(0);  // a file from before the scale: 1
  write(f);
  ASSERT_TRUE(RadioMap::Load(path).ok());
  EXPECT_EQ(RadioMap::Load(path)->accuracy_scale(), 1);
  f.set_format_version(7);
  write(f);
  refused("format_version 7");
  std::ofstream(path, std::ios::binary | std::ios::trunc) << "\xff\xff\xff garbage";
  refused("not a radio map");
  EXPECT_EQ(RadioMap::Load(dir + "/missing.radio").status().code(), absl::StatusCode::kNotFound);
}

// Walks that each hear the access points a little differently (another
// phone, another day): a scan's nearest fingerprints are consecutive scans
// of one walk, close together, so their spread claims more than the fix
// can give. Checked walk against walk, the map scales it until the median
// error is what the stated sigma implies, and the scale is kept in the file.
TEST(RadioMapTest, TheStatedAccuracyIsCheckedAgainstTheOtherSurveyWalks) {
  Venue venue(9);
  RadioMap walks, anonymous;
  // Five walks along the same corridors (y = 4, 8, ... 36 m), a scan every 2 m.
  for (int source = 0; source < 5; ++source) {
    const std::vector<double> bias = venue.WalkBias(6);
    for (double y = 4; y <= 36; y += 4) {
      for (double x = source % 2; x <= 60; x += 2) {
        const BeaconScan scan = venue.Scan({x, y}, 0, /*noise_db=*/1, &bias);
        walks.Add(scan, {x, y}, 0, source);
        anonymous.Add(scan, {x, y}, 0);
      }
    }
  }
  walks.Prepare();
  anonymous.Prepare();
  EXPECT_EQ(anonymous.accuracy_scale(), 1);  // no walks to check against
  EXPECT_GT(walks.accuracy_scale(), 1.2);
  // Scans of a walk the map has never seen, along the same corridors: the
  // median of error / stated sigma, against the 1.177 of a 2-D Gaussian.
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> ux(0, 60);
  std::uniform_int_distribution<int> corridor(1, 9);
  const std::vector<double> bias = venue.WalkBias(6);
  std::vector<std::pair<Eigen::Vector2d, BeaconScan>> queries;
  for (int i = 0; i < 400; ++i) {
    const Eigen::Vector2d at(ux(rng), 4.0 * corridor(rng));
    queries.emplace_back(at, venue.Scan(at, 0, 1, &bias));
  }
  auto median_ratio = [&](const RadioMap& map) {
    std::vector<double> ratio;
    for (const auto& [at, scan] : queries) {
      const std::optional<BeaconFix> fix = map.Locate(scan);
      if (fix) ratio.push_back((Eigen::Vector2d(fix->x_m, fix->y_m) - at).norm() / fix->accuracy_m);
    }
    std::nth_element(ratio.begin(), ratio.begin() + ratio.size() / 2, ratio.end());
    return ratio[ratio.size() / 2];
  };
  const double raw = median_ratio(anonymous), scaled = median_ratio(walks);
  EXPECT_GT(raw, 1.5);
  EXPECT_LT(std::abs(std::log(scaled / 1.1774)), std::abs(std::log(raw / 1.1774)));
  EXPECT_NEAR(scaled, 1.1774, 0.35);
  const std::string path = testing::ScratchDir() + "/walks.radio";
  ASSERT_TRUE(walks.Save(path, "walks").ok());
  absl::StatusOr<RadioMap> back = RadioMap::Load(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->accuracy_scale(), walks.accuracy_scale());
}

TEST(RadioMapTest, SettingsAreChecked) {
  std::string error;
  EXPECT_TRUE(RadioMapSettings().IsValid(&error));
  RadioMapSettings s;
  s.k = 0;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("k must"), std::string::npos);
  s = RadioMapSettings();
  s.missing_dbm = 5;
  EXPECT_FALSE(s.IsValid(&error));
  s = RadioMapSettings();
  s.estimator = "gp";
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("knn or pathloss"), std::string::npos) << error;
}

BeaconScan BleReading(const std::string& id, int64_t t_ns, double rssi_dbm = -70) {
  BeaconScan scan;
  scan.t_ns = t_ns;
  BeaconObservation o;
  o.t_ns = t_ns;
  o.id = id;
  o.kind = BeaconKind::kBle;
  o.rssi_dbm = rssi_dbm;
  scan.observations.push_back(o);
  return scan;
}

// A window opens at a reading and closes window_s later with each beacon's
// latest reading; readings far from the scan's time, and windows across a
// gap, start over; clocks at the ends of int64 do not break it.
TEST(BleWindowTest, GathersReadingsIntoOneScanPerWindow) {
  BleWindow w(2.0);
  EXPECT_FALSE(w.Add(BleReading("a", 1'000'000'000)));
  EXPECT_FALSE(w.Add(BleReading("b", 1'500'000'000)));
  EXPECT_FALSE(w.Add(BleReading("a", 2'000'000'000, -60)));  // a's newer reading
  std::optional<BeaconScan> got = w.Add(BleReading("c", 3'000'000'000));
  ASSERT_TRUE(got);
  ASSERT_EQ(got->observations.size(), 3u);
  EXPECT_EQ(got->t_ns, 3'000'000'000);
  for (const BeaconObservation& o : got->observations) {
    if (o.id == "a") {
      EXPECT_EQ(o.rssi_dbm, -60);
    }
  }
  // Each reading goes into one window: the next opens empty.
  EXPECT_FALSE(w.Add(BleReading("d", 3'500'000'000)));
  // After a gap the old readings are gone and the window opens again.
  EXPECT_FALSE(w.Add(BleReading("e", 20'000'000'000)));
  got = w.Add(BleReading("f", 22'000'000'000));
  ASSERT_TRUE(got);
  EXPECT_EQ(got->observations.size(), 2u);
  // A reading whose own time is far from its scan's (a cached one) is left out.
  BeaconScan cached = BleReading("g", 30'000'000'000);
  cached.observations[0].t_ns = 1;
  EXPECT_FALSE(w.Add(cached));
  // Extreme clocks: no overflow, windows still close.
  BleWindow x(2.0);
  EXPECT_FALSE(x.Add(BleReading("a", INT64_MIN + 1)));
  EXPECT_FALSE(x.Add(BleReading("b", INT64_MAX - 1)));  // far: starts over
  EXPECT_FALSE(x.Add(BleReading("c", INT64_MAX - 1)));
  // A hostile client naming thousands of beacons: at most kMaxReadings held.
  BleWindow y(2.0);
  for (int i = 0; i < 1000; ++i) y.Add(BleReading(absl::StrCat("id", i), 1'000'000 * i));
  got = y.Add(BleReading("last", 2'000'000'000));
  ASSERT_TRUE(got);
  EXPECT_EQ(got->observations.size(), BleWindow::kMaxReadings);
}

}  // namespace
}  // namespace headway::radio
