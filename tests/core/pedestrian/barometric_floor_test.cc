#include "core/pedestrian/barometric_floor.h"

#include <random>

#include "core/state_io.h"
#include "gtest/gtest.h"

namespace headway {
namespace {

constexpr int64_t kSecond = 1'000'000'000;

// Pressure `height_m` above a 1000 hPa reference (the inverse of the
// barometric formula), with the noise of a phone's barometer.
double PressureAt(double height_m, std::mt19937_64* rng) {
  std::normal_distribution<double> noise(0, 0.02);
  return 1000 * std::pow(1 - height_m / 44330.8, 5.25588) + noise(*rng);
}

TEST(BarometricFloorTest, HeightFromPressureIsAboutEightMetresPerHectopascal) {
  EXPECT_NEAR(HeightFromPressureM(1012.25, 1013.25), 8.3, 0.1);
  EXPECT_NEAR(HeightFromPressureM(1013.25, 1013.25), 0.0, 1e-12);
  EXPECT_LT(HeightFromPressureM(1014.25, 1013.25), 0);
}

TEST(BarometricFloorTest, FollowsStairsDownTwoFloorsAndBackWithoutFlicker) {
  std::mt19937_64 rng(7);
  BarometricFloorTracker tracker;
  EXPECT_FALSE(tracker.floor().has_value());
  tracker.Reset(0);
  // 10 Hz for 200 s: 40 s on floor 0, down 7 m over 20 s, 60 s on floor -2,
  // up again, and a slow weather drift of 0.05 hPa (~0.4 m) throughout.
  int changes = 0;
  std::optional<int> last;
  std::vector<int> seen;
  for (int i = 0; i < 2000; ++i) {
    const double t = i * 0.1;
    double h = 0;
    if (t >= 40 && t < 60) h = -7 * (t - 40) / 20;
    if (t >= 60 && t < 120) h = -7;
    if (t >= 120 && t < 140) h = -7 + 7 * (t - 120) / 20;
    const double drift_hpa = 0.05 * t / 200;
    ASSERT_TRUE(
        tracker.Update({static_cast<int64_t>(t * kSecond), PressureAt(h, &rng) + drift_hpa}).ok());
    const std::optional<int> f = tracker.floor();
    ASSERT_TRUE(f.has_value());
    if (last && *f != *last) ++changes;
    last = f;
    if (i == 1000) {
      EXPECT_EQ(*f, -2) << tracker.height_m();
    }
  }
  EXPECT_EQ(*tracker.floor(), 0);
  EXPECT_EQ(changes, 4);  // -1, -2 on the way down, -1, 0 on the way up
}

// A storey lower than the setting's (2.1 m against 3.5: 0.6 of one, inside
// the hysteresis) still counts when the walker takes the stairs down it.
// The same 2.1 m as a slow drift (0.04 m/s, not a climb: weather, a long
// ramp) stays within the hysteresis.
TEST(BarometricFloorTest, ALowStoreyTakenByTheStairsCounts) {
  for (const bool stairs : {true, false}) {
    std::mt19937_64 rng(11);
    BarometricFloorTracker tracker;
    tracker.Reset(0);
    for (int i = 0; i < 700; ++i) {  // 10 Hz for 70 s
      const double t = i * 0.1;
      const double rate = stairs ? 0.3 : 0.042;  // m/s, down from t = 5 s
      const double h = -std::min(2.1, rate * std::max(0.0, t - 5));
      ASSERT_TRUE(tracker.Update({static_cast<int64_t>(t * kSecond), PressureAt(h, &rng)}).ok());
      if (!stairs) {
        ASSERT_EQ(*tracker.floor(), 0) << "t " << t;
      }
    }
    EXPECT_EQ(*tracker.floor(), stairs ? -1 : 0) << tracker.height_m();
  }
}

// Down the stairs to a landing at exactly half a storey (1.75 m), then
// standing there with a noisy barometer (0.05 hPa, ~0.4 m): the floor may
// change once, never back and forth.
TEST(BarometricFloorTest, ALandingAtHalfAStoreyDoesNotFlicker) {
  for (uint64_t seed = 1; seed <= 20; ++seed) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> noise(0, 0.05);
    BarometricFloorTracker tracker;
    tracker.Reset(0);
    int changes = 0;
    int last = 0;
    for (int i = 0; i < 600; ++i) {  // 10 Hz for 60 s
      const double t = i * 0.1;
      const double h = -std::min(1.75, 0.3 * std::max(0.0, t - 5));
      const double hpa = 1000 * std::pow(1 - h / 44330.8, 5.25588) + noise(rng);
      ASSERT_TRUE(tracker.Update({static_cast<int64_t>(t * kSecond), hpa}).ok());
      changes += *tracker.floor() != last;
      last = *tracker.floor();
    }
    EXPECT_LE(changes, 1) << "seed " << seed;
  }
}

TEST(BarometricFloorTest, ClimbingNeedsSpeedAndAFreshReading) {
  std::mt19937_64 rng(3);
  BarometricFloorTracker tracker;
  tracker.Reset(0);
  // Level for 10 s, then down at 0.25 m/s for 10 s; 10 Hz.
  for (int i = 0; i < 200; ++i) {
    const double t = i * 0.1;
    const double h = t < 10 ? 0 : -0.25 * (t - 10);
    ASSERT_TRUE(tracker.Update({static_cast<int64_t>(t * kSecond), PressureAt(h, &rng)}).ok());
    if (i == 95) {
      EXPECT_FALSE(tracker.climbing(static_cast<int64_t>(t * kSecond)))
          << tracker.vertical_speed_mps();
    }
  }
  const int64_t last = static_cast<int64_t>(19.9 * kSecond);
  EXPECT_NEAR(tracker.vertical_speed_mps(), -0.25, 0.08);
  EXPECT_TRUE(tracker.climbing(last));
  EXPECT_TRUE(tracker.climbing(last - kSecond));       // a step before the newest reading
  EXPECT_FALSE(tracker.climbing(last + 3 * kSecond));  // the barometer fell silent
}

TEST(BarometricFloorTest, DamagedStateIsRefused) {
  BarometricFloorTracker tracker;
  tracker.Reset(1);
  ASSERT_TRUE(tracker.Update({kSecond, 990.0}).ok());
  StateWriter w;
  BarometricFloorTracker::Serialize(tracker, w);
  {
    StateReader r(w.bytes());
    BarometricFloorTracker back;
    BarometricFloorTracker::Serialize(back, r);
    EXPECT_FALSE(r.failed());
    EXPECT_EQ(back.floor(), 1);
  }
  // The reference pressure (the 5th field, after 2 bools and 2 ints) set to 0.
  std::string bytes = w.bytes();
  const size_t at = 2 * sizeof(bool) + 2 * sizeof(int);
  const double zero = 0;
  bytes.replace(at, sizeof zero, reinterpret_cast<const char*>(&zero), sizeof zero);
  StateReader r(bytes);
  BarometricFloorTracker back;
  BarometricFloorTracker::Serialize(back, r);
  EXPECT_TRUE(r.failed());
}

TEST(BarometricFloorTest, RefusesAbsurdReadingsWithoutLosingItsState) {
  BarometricFloorTracker tracker;
  tracker.Reset(3);
  ASSERT_TRUE(tracker.Update({kSecond, 990.0}).ok());
  EXPECT_FALSE(tracker.Update({2 * kSecond, 1e6}).ok());
  EXPECT_FALSE(tracker.Update({3 * kSecond, std::nan("")}).ok());
  EXPECT_FALSE(tracker.Update({kSecond, 990.0}).ok());  // not after the previous one
  EXPECT_EQ(*tracker.floor(), 3);
  EXPECT_NEAR(tracker.height_m(), 0.0, 1e-9);
  BarometricFloorSettings bad;
  bad.floor_height_m = 0;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("floor_height_m"), std::string::npos);
  EXPECT_TRUE(BarometricFloorSettings{}.IsValid(&error));
}

}  // namespace
}  // namespace headway
