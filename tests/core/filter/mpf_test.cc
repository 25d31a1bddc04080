#include "core/filter/mpf.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <random>
#include <vector>

#include "core/geometry.h"
#include "gtest/gtest.h"
#include "opencv2/core.hpp"

namespace headway::filter {
namespace {

// A corridor 30 m long (x) and 2 m wide (y in [0, 2]), closed at both ends,
// with its centre line as the accessible path. No image: free everywhere.
map::FloorMap Corridor() {
  map::FloorMap m;
  m.id = "corridor";
  m.walls = {{{0, 0}, {30, 0}}, {{0, 2}, {30, 2}}, {{0, 0}, {0, 2}}, {{30, 0}, {30, 2}}};
  m.paths = {{{0, 1}, {30, 1}}};
  return m;
}

constexpr double kEast = kPi / 2;

// A step the default eq. (10) model makes 0.746 m long.
StepInput Step(double heading_rad, int k) {
  StepInput s;
  s.t_ns = k * 550'000'000LL;
  s.frequency_hz = 1.8;
  s.accel_variance = 0;
  s.length_m = 0.746;
  s.heading_rad = heading_rad;
  return s;
}

class MpfTest : public ::testing::Test {
 protected:
  MpfTest() : map_(Corridor()) {}
  Mpf Make(MpfSettings s = {}) {
    std::string err;
    EXPECT_TRUE(s.IsValid(&err)) << err;
    return Mpf(&map_, s, StepLengthModel());
  }
  MapContext map_;
};

TEST_F(MpfTest, InitialParticlesStayOnTheCentresSideOfWalls) {
  Mpf f = Make();
  f.Initialize({Eigen::Vector2d(2, 1), 3.0});  // wide: many draws land beyond a wall
  ASSERT_EQ(f.live(), 500);
  for (const Eigen::Vector2d& p : f.positions()) {
    EXPECT_GT(p.y(), 0);
    EXPECT_LT(p.y(), 2);
    EXPECT_GT(p.x(), 0);
  }
}

TEST_F(MpfTest, FollowsAStraightWalk) {
  Mpf f = Make();
  f.Initialize({Eigen::Vector2d(2, 1), 0.5});
  for (int k = 0; k < 20; ++k) f.OnStep(Step(kEast, k));
  const FilterEstimate e = f.Estimate();
  EXPECT_NEAR(e.xy_m.x(), 2 + 20 * 0.746, 1.0);
  EXPECT_NEAR(e.xy_m.y(), 1.0, 0.5);
  EXPECT_NEAR(e.heading_rad, kEast, 0.1);
  EXPECT_GT(e.radius67_m, 0);
  EXPECT_LE(e.radius67_m, e.radius95_m);
  EXPECT_EQ(f.counters().steps, 20);
}

// The 67 % and 95 % radii are order statistics of the particles' distances
// from the estimate, exactly: for a cloud spread by steps, and for a
// micrometre one just seeded.
TEST_F(MpfTest, RadiiAreTheParticlesDistanceQuantiles) {
  for (double sigma_m : {0.8, 1e-6}) {
    Mpf f = Make();
    f.Initialize({Eigen::Vector2d(5, 1), sigma_m});
    const int steps = sigma_m > 0.1 ? 3 : 0;
    for (int k = 0; k < steps; ++k) f.OnStep(Step(kEast, k));
    const FilterEstimate e = f.Estimate();
    const float cx = static_cast<float>(e.xy_m.x()), cy = static_cast<float>(e.xy_m.y());
    std::vector<float> d2;
    for (const Eigen::Vector2d& p : f.positions()) {
      const float dx = static_cast<float>(p.x()) - cx, dy = static_cast<float>(p.y()) - cy;
      d2.push_back(dx * dx + dy * dy);
    }
    std::sort(d2.begin(), d2.end());
    const int n = static_cast<int>(d2.size());
    ASSERT_GT(n, 100);
    auto rank = [n](double q) { return std::min(n - 1, static_cast<int>(q * n)); };
    EXPECT_EQ(e.radius67_m, std::sqrt(d2[rank(0.67)])) << sigma_m;
    EXPECT_EQ(e.radius95_m, std::sqrt(d2[rank(0.95)])) << sigma_m;
    EXPECT_LT(e.radius67_m, e.radius95_m) << sigma_m;
  }
}

// The pipeline seeds the particles before the recogniser knows the mode
// and tells the filter later: the estimate then carries that mode, also
// through the motion-label split that a later change opens.
TEST_F(MpfTest, TheEstimateCarriesTheModeTheFilterWasGiven) {
  MpfSettings s;
  s.motion_labels = true;
  Mpf f = Make(s);
  f.Initialize({Eigen::Vector2d(5, 1), 0.3});
  f.OnStep(Step(kEast, 0));
  EXPECT_EQ(f.Estimate().mode_label, CarryingMode::kUnknown);
  f.set_mode(CarryingMode::kPocket);
  f.OnStep(Step(kEast, 1));
  EXPECT_EQ(f.Estimate().mode_label, CarryingMode::kPocket);
  ModeChange mc;
  mc.to = CarryingMode::kCalling;
  mc.p_motion = 0.2;  // the set that stays in the pocket is the stronger one
  f.OnModeChange(mc);
  ASSERT_TRUE(f.split_open());
  f.OnStep(Step(kEast, 2));
  EXPECT_EQ(f.Estimate().mode_label, CarryingMode::kPocket);
}

TEST_F(MpfTest, WallsTeachTheHeadingBias) {
  MpfSettings s;
  s.path_constraint = false;  // only the walls may correct the compass
  Mpf f = Make(s);
  f.Initialize({Eigen::Vector2d(1, 1), 0.3});
  const double compass_error = 10 * kPi / 180;
  for (int k = 0; k < 35; ++k) f.OnStep(Step(kEast + compass_error, k));
  const FilterEstimate e = f.Estimate();
  EXPECT_NEAR(e.heading_bias_rad, -compass_error, 4 * kPi / 180);  // eq. (12)
  EXPECT_GT(e.xy_m.y(), 0);
  EXPECT_LT(e.xy_m.y(), 2);
}

TEST_F(MpfTest, PathConstraintPullsHeadingsToThePath) {
  Mpf with = Make();
  MpfSettings s;
  s.path_constraint = false;
  Mpf without = Make(s);
  for (Mpf* f : {&with, &without}) {
    f->Initialize({Eigen::Vector2d(1, 1), 0.2});
    for (int k = 0; k < 3; ++k) f->OnStep(Step(kEast + 0.2, k));
  }
  // Eq. (5): 0.2 rad off the path becomes 0.2 * 2 * 0.2 / pi.
  EXPECT_LT(std::abs(with.Estimate().heading_rad - kEast),
            0.5 * std::abs(without.Estimate().heading_rad - kEast));
}

TEST_F(MpfTest, WalkingIntoAWallTriggersRecovery) {
  Mpf f = Make();
  f.Initialize({Eigen::Vector2d(5, 1), 0.2});
  for (int k = 0; k < 6; ++k) f.OnStep(Step(0.0, k));  // north, through the wall
  EXPECT_GT(f.counters().recoveries, 0);
  EXPECT_GT(f.counters().wall_deaths, 500);
  EXPECT_EQ(f.live(), 500);  // re-seeded, never empty
}

// A corridor 100 m long and 2 m wide with an image in which only its inside
// is free: particles re-seeded beyond its walls die at the next step, and its
// ends are far from where the tests below trap the cloud.
map::FloorMap LongCorridor() {
  map::FloorMap m;
  m.walls = {{{0, 0}, {100, 0}}, {{0, 2}, {100, 2}}, {{0, 0}, {0, 2}}, {{100, 0}, {100, 2}}};
  m.resolution_m = 0.1;
  m.image = cv::Mat(20, 1000, CV_8UC1, cv::Scalar(255));
  return m;
}

// Walks a filter `steps` steps at `heading`, up to and including its first
// recovery; the spread of x just after that recovery (-1: none).
double WalkToATrap(Mpf* f, double heading, int steps, int* k) {
  for (int i = 0; i < steps; ++i) {
    const int64_t before = f->counters().recoveries;
    f->OnStep(Step(heading, (*k)++));
    if (f->counters().recoveries == before) continue;
    double mean = 0, sq = 0;
    for (const Eigen::Vector2d& p : f->positions()) mean += p.x();
    mean /= f->live();
    for (const Eigen::Vector2d& p : f->positions()) sq += (p.x() - mean) * (p.x() - mean);
    return std::sqrt(sq / f->live());
  }
  return -1;
}

MpfSettings RecoverySettings() {
  MpfSettings s;
  s.path_constraint = false;  // it would turn the steps along the corridor
  return s;
}

// A cloud in the wrong place can live tens of steps between traps (it
// walks about a room the walker is not in). Each re-seed must still be wider
// than the last, or the cloud is put back where it was trapped: here the
// walker turns into a corridor's side wall every ~20 steps.
TEST(MpfRecoveryTest, RecoveriesTensOfStepsApartReSeedWiderEachTime) {
  const MapContext map(LongCorridor());
  Mpf f(&map, RecoverySettings(), StepLengthModel());
  f.Initialize({Eigen::Vector2d(55, 1), 0.2});
  int k = 0;
  ASSERT_LT(WalkToATrap(&f, -kEast, 15, &k), 0);
  // North, into the side wall; then along the corridor, and again.
  const double first_m = WalkToATrap(&f, 0, 6, &k);
  ASSERT_LT(WalkToATrap(&f, kEast, 15, &k), 0);
  const double second_m = WalkToATrap(&f, 0, 6, &k);
  ASSERT_LT(WalkToATrap(&f, -kEast, 15, &k), 0);
  const double third_m = WalkToATrap(&f, 0, 6, &k);
  EXPECT_EQ(f.counters().recoveries, 3);
  // Each re-seed draws x around the centre with the recovery's sigma: 1 m
  // doubled per recovery within the memory (the start counts as one), up to
  // recovery_max_sigma_m. A draw outside the 2 m strip is retried 8 times,
  // then put at the centre: 2, 4 and 8 m give spreads of ~2, ~3.7 and ~6 m.
  // A 10-step memory re-seeds each at 1 m.
  EXPECT_NEAR(first_m, 2.0, 0.4);
  EXPECT_NEAR(second_m, 3.7, 0.7);
  EXPECT_GT(third_m, 4.5);
  // Fixes that re-seed the cloud elsewhere are a new start: the next trap
  // re-seeds at 2 m again, not 8.
  BeaconFix far;
  far.x_m = 20;
  far.y_m = 1;
  far.accuracy_m = 0.5;
  for (int i = 0; i < 3; ++i) f.OnFix(far);
  ASSERT_EQ(f.counters().recoveries, 4);
  ASSERT_LT(WalkToATrap(&f, kEast, 15, &k), 0);
  EXPECT_NEAR(WalkToATrap(&f, 0, 12, &k), 2.0, 0.4);
}

// An initialisation is a new start too, however long after the last
// recovery: the first trap after it re-seeds at 2 m (1 m if the time since
// the last recovery ran on from before it).
TEST(MpfRecoveryTest, AnInitialisationRestartsTheWidening) {
  MpfSettings s = RecoverySettings();
  s.recovery_memory_steps = 30;
  const MapContext map(LongCorridor());
  Mpf f(&map, s, StepLengthModel());
  f.Initialize({Eigen::Vector2d(20, 1), 0.2});
  int k = 0;
  ASSERT_LT(WalkToATrap(&f, kEast, 40, &k), 0);  // past the memory
  f.Initialize({Eigen::Vector2d(60, 1), 0.2});
  EXPECT_NEAR(WalkToATrap(&f, 0, 6, &k), 2.0, 0.4);
}

TEST_F(MpfTest, OutlierFixIsIgnoredUntilFixesAgree) {
  Mpf f = Make();
  f.Initialize({Eigen::Vector2d(5, 1), 0.5});
  BeaconFix far;
  far.x_m = 25;
  far.y_m = 1;
  far.accuracy_m = 1;
  f.OnFix(far);
  EXPECT_EQ(f.counters().fixes_rejected, 1);
  EXPECT_NEAR(f.Estimate().xy_m.x(), 5, 1.0);
  f.OnFix(far);
  f.OnFix(far);  // the third in a row: the filter was the one that was lost
  EXPECT_NEAR(f.Estimate().xy_m.x(), 25, 1.5);
  EXPECT_EQ(f.counters().recoveries, 1);
  BeaconFix near = far;
  near.x_m = 24.5;
  f.OnFix(near);  // agrees: weights, no rejection
  EXPECT_EQ(f.counters().fixes_rejected, 3);
}

// The headings' sines and cosines live in per-thread scratch for the step
// that computes them. Filters that take turns on one thread (sessions on a
// worker) must not see each other's: each gives exactly what it gives alone,
// fixes between steps included.
TEST_F(MpfTest, FiltersTakingTurnsOnAThreadKeepTheirOwnHeadings) {
  auto step = [&](Mpf* f, double heading, int k) {
    f->OnStep(Step(heading + 0.05 * std::sin(k), k));
  };
  auto fix = [&](Mpf* f) {
    BeaconFix b;
    b.x_m = f->Estimate().xy_m.x() + 0.3;
    b.y_m = 1;
    b.accuracy_m = 2;
    f->OnFix(b);
  };
  Mpf alone = Make();
  alone.Initialize({Eigen::Vector2d(2, 1), 0.5});
  std::vector<FilterEstimate> want;
  for (int k = 0; k < 15; ++k) {
    step(&alone, kEast, k);
    if (k % 3 == 2) fix(&alone);
    want.push_back(alone.Estimate());
  }
  Mpf a = Make(), other = Make();
  a.Initialize({Eigen::Vector2d(2, 1), 0.5});
  other.Initialize({Eigen::Vector2d(28, 1), 0.5});
  for (int k = 0; k < 15; ++k) {
    step(&a, kEast, k);
    step(&other, -kEast, k);  // walks the other way: other sines and cosines
    if (k % 3 == 2) {
      fix(&a);  // after the other filter's step
      fix(&other);
    }
    ASSERT_EQ(a.Estimate().heading_rad, want[k].heading_rad) << "step " << k;
    ASSERT_EQ(a.Estimate().xy_m, want[k].xy_m) << "step " << k;
  }
}

TEST_F(MpfTest, SnapshotContinuesExactly) {
  Mpf a = Make();
  a.Initialize({Eigen::Vector2d(2, 1), 0.5});
  for (int k = 0; k < 10; ++k) a.OnStep(Step(kEast + 0.05 * std::sin(k), k));
  StateWriter w;
  a.SaveState(&w);
  Mpf b = Make();
  StateReader r(w.bytes());
  b.LoadState(&r);
  ASSERT_FALSE(r.failed());
  ASSERT_TRUE(r.at_end());
  for (int k = 10; k < 25; ++k) {
    a.OnStep(Step(kEast + 0.05 * std::sin(k), k));
    b.OnStep(Step(kEast + 0.05 * std::sin(k), k));
    ASSERT_EQ(a.Estimate().xy_m, b.Estimate().xy_m) << "step " << k;
    ASSERT_EQ(a.Estimate().heading_rad, b.Estimate().heading_rad);
  }
  // A snapshot of another particle budget is refused.
  MpfSettings small;
  small.max_particles = 100;
  Mpf c = Make(small);
  StateReader r2(w.bytes());
  c.LoadState(&r2);
  EXPECT_TRUE(r2.failed());
}

TEST_F(MpfTest, DamagedValuesInASnapshotAreRefused) {
  // A mutated snapshot restored a particle heading of -1.1e32 rad and froze
  // the service in the eq. (5-6) angle wrap (issue 13, probe finding 8).
  Mpf a = Make();
  a.Initialize({Eigen::Vector2d(2, 1), 0.5});
  for (int k = 0; k < 5; ++k) a.OnStep(Step(kEast, k));
  StateWriter w;
  a.SaveState(&w);
  const int n = a.Estimate().particles;
  ASSERT_GT(n, 0);
  // Layout: capacity, count, then float arrays x, y, bias, alpha, beta,
  // gamma, factor, heading of `n` each.
  auto damaged = [&](int array, float value) {
    std::string bytes = w.bytes();
    std::memcpy(&bytes[8 + (array * n + n / 2) * sizeof(float)], &value, sizeof value);
    Mpf b = Make();
    StateReader r(bytes);
    b.LoadState(&r);
    return r.failed();
  };
  EXPECT_FALSE(damaged(7, 1.5f));  // a plausible heading
  EXPECT_TRUE(damaged(7, -1.1e32f));
  EXPECT_TRUE(damaged(0, NAN));
  EXPECT_TRUE(damaged(1, 3e30f));
  EXPECT_TRUE(damaged(6, -3));  // a beacon factor is in [0, 1]
  // And the wrap itself is total: no loop to spin in.
  for (float h : {-1.1e32f, 3e38f, INFINITY, NAN}) (void)map_.paths.Apply(15, 1, h);  // returns
  EXPECT_NEAR(map_.paths.Apply(15, 1, 1000 * kPi + 0.1), map_.paths.Apply(15, 1, 0.1), 1e-3);
}

TEST_F(MpfTest, MotionLabelSplitResolvesForTheHypothesisTheWallsAllow) {
  MpfSettings s;
  s.motion_labels = true;
  Mpf f = Make(s);
  f.set_mode(CarryingMode::kHandheld);
  f.Initialize({Eigen::Vector2d(2, 1), 0.3});
  for (int k = 0; k < 5; ++k) f.OnStep(Step(kEast, k));
  // The phone turned by +90 deg at the ear; the walker did not.
  ModeChange mc;
  mc.from = CarryingMode::kHandheld;
  mc.to = CarryingMode::kCalling;
  mc.offset_rad = kPi / 2;
  mc.p_motion = 0.5;
  f.OnModeChange(mc);
  EXPECT_TRUE(f.split_open());
  // The device heading, compensated (as the pipeline does) once the
  // changed set wins and hands its offset over.
  double compensation = 0;
  std::optional<double> accepted;
  for (int k = 5; k < 14; ++k) {
    f.OnStep(Step(kEast + kPi / 2 + compensation, k));
    if (std::optional<double> d = f.TakeAcceptedOffset()) {
      accepted = d;
      compensation -= *d;
    }
  }
  EXPECT_FALSE(f.split_open());
  ASSERT_TRUE(accepted.has_value());
  EXPECT_EQ(*accepted, kPi / 2);
  EXPECT_EQ(f.Estimate().mode_label, CarryingMode::kCalling);
  EXPECT_NEAR(f.Estimate().heading_rad, kEast, 0.2);
  EXPECT_NEAR(f.Estimate().heading_bias_rad, 0, 0.1);
  // Eq. (15): p_record moved from 0.5 towards the winning share (capped 0.9).
  EXPECT_GT(f.p_record()[static_cast<int>(CarryingMode::kCalling)], 0.6);
}

// NearestFree searches rings of pixels outwards; each ring's cells are
// visited without scanning its whole square. Against a brute-force search
// of every pixel (the nearest free one; the first in row order at a tie).
TEST(MapContextTest, NearestFreeIsTheNearestFreePixel) {
  map::FloorMap m;
  m.resolution_m = 0.1;
  m.image = cv::Mat(120, 200, CV_8UC1, cv::Scalar(0));  // occupied
  std::mt19937 rng(5);
  for (int k = 0; k < 40; ++k) {  // free blocks
    const int r = static_cast<int>(rng() % 110), c = static_cast<int>(rng() % 190);
    m.image(cv::Rect(c, r, 1 + static_cast<int>(rng() % 10), 1 + static_cast<int>(rng() % 10))) =
        cv::Scalar(255);
  }
  const MapContext map(m);
  std::uniform_real_distribution<double> x(-2, 22), y(-2, 14);
  int found = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Vector2d p(x(rng), y(rng));
    const double max_m = 1.5;
    const std::optional<Eigen::Vector2d> got = map.NearestFree(p, max_m);
    // Brute force over the same ring offsets: the smallest ring with a free
    // cell, its nearest cell.
    std::optional<Eigen::Vector2d> want;
    if (map.IsFree(static_cast<float>(p.x()), static_cast<float>(p.y()))) want = p;
    const int max_ring = static_cast<int>(std::ceil(max_m / m.resolution_m));
    for (int ring = 1; ring <= max_ring && !want; ++ring) {
      double best = INFINITY;
      for (int dy = -ring; dy <= ring; ++dy)
        for (int dx = -ring; dx <= ring; ++dx) {
          if (std::max(std::abs(dx), std::abs(dy)) != ring) continue;
          const Eigen::Vector2d q = p + Eigen::Vector2d(dx, dy) * m.resolution_m;
          if (!map.IsFree(static_cast<float>(q.x()), static_cast<float>(q.y()))) continue;
          if ((q - p).squaredNorm() < best) best = (q - p).squaredNorm(), want = q;
        }
    }
    ASSERT_EQ(got.has_value(), want.has_value()) << p.transpose();
    if (got) {
      EXPECT_EQ(*got, *want) << p.transpose();
      ++found;
    }
  }
  EXPECT_GT(found, 50);
  EXPECT_LT(found, 200);  // some points have nothing free within 1.5 m
}

TEST(MpfSettingsTest, RejectsBadValues) {
  std::string err;
  MpfSettings s;
  EXPECT_TRUE(s.IsValid(&err));
  s.max_particles = 0;
  EXPECT_FALSE(s.IsValid(&err));
  EXPECT_NE(err.find("max_particles"), std::string::npos);
  s = MpfSettings();
  s.r_min_m = 0;
  EXPECT_FALSE(s.IsValid(&err));
  s = MpfSettings();
  s.min_factor = 1.5;
  EXPECT_FALSE(s.IsValid(&err));
  // The step counter saturates one past the memory: an int's range bounds it.
  s = MpfSettings();
  s.recovery_memory_steps = INT32_MAX;
  EXPECT_FALSE(s.IsValid(&err));
  EXPECT_NE(err.find("recovery_memory_steps"), std::string::npos);
  s.recovery_memory_steps = 1'000'000;
  EXPECT_TRUE(s.IsValid(&err)) << err;
}

}  // namespace
}  // namespace headway::filter
