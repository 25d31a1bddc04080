#include "core/map/geometry2d.h"

#include <random>

#include "core/geometry.h"
#include "core/map/path_constraint.h"
#include "core/map/wall_index.h"
#include "core/sim/office.h"
#include "gtest/gtest.h"

namespace headway::map {
namespace {

using V = Eigen::Vector2d;

// Reference: orientation tests with exact collinear handling.
bool ReferenceIntersect(const V& p0, const V& p1, const V& q0, const V& q1) {
  auto orient = [](const V& a, const V& b, const V& c) {
    const double v = (b.x() - a.x()) * (c.y() - a.y()) - (b.y() - a.y()) * (c.x() - a.x());
    return (v > 0) - (v < 0);
  };
  auto on = [](const V& a, const V& b, const V& c) {
    return std::min(a.x(), b.x()) <= c.x() && c.x() <= std::max(a.x(), b.x()) &&
           std::min(a.y(), b.y()) <= c.y() && c.y() <= std::max(a.y(), b.y());
  };
  const int o1 = orient(p0, p1, q0), o2 = orient(p0, p1, q1), o3 = orient(q0, q1, p0),
            o4 = orient(q0, q1, p1);
  if (o1 != o2 && o3 != o4) return true;
  return (o1 == 0 && on(p0, p1, q0)) || (o2 == 0 && on(p0, p1, q1)) ||
         (o3 == 0 && on(q0, q1, p0)) || (o4 == 0 && on(q0, q1, p1));
}

TEST(GeometryTest, SegmentIntersectionHandCases) {
  EXPECT_TRUE(SegmentsIntersect(V(0, 0), V(2, 2), V(0, 2), V(2, 0)));   // X
  EXPECT_FALSE(SegmentsIntersect(V(0, 0), V(1, 1), V(2, 0), V(3, 1)));  // apart
  EXPECT_TRUE(SegmentsIntersect(V(0, 0), V(2, 0), V(1, 0), V(1, 5)));   // T touch
  EXPECT_TRUE(SegmentsIntersect(V(0, 0), V(2, 0), V(1, 0), V(3, 0)));   // collinear overlap
  EXPECT_FALSE(SegmentsIntersect(V(0, 0), V(1, 0), V(2, 0), V(3, 0)));  // collinear apart
  EXPECT_FALSE(SegmentsIntersect(V(0, 0), V(1, 0), V(0, 1), V(1, 1)));  // parallel
  EXPECT_NEAR(PointSegmentDistance(V(1, 1), V(0, 0), V(2, 0)), 1.0, 1e-12);
  EXPECT_NEAR(PointSegmentDistance(V(3, 0), V(0, 0), V(2, 0)), 1.0, 1e-12);
}

TEST(GeometryTest, SegmentIntersectionAgreesWithReferenceOnRandomSegments) {
  std::mt19937_64 rng(99);
  std::uniform_int_distribution<int> coord(0, 6);  // small integer grid: many touching cases
  for (int i = 0; i < 20000; ++i) {
    V p[4];
    for (V& v : p) v = V(coord(rng), coord(rng));
    ASSERT_EQ(SegmentsIntersect(p[0], p[1], p[2], p[3]), ReferenceIntersect(p[0], p[1], p[2], p[3]))
        << p[0].transpose() << " " << p[1].transpose() << " | " << p[2].transpose() << " "
        << p[3].transpose();
  }
}

TEST(WallIndexTest, MatchesBruteForceOnTheOffice) {
  const auto& office = sim::BuiltInOffice();
  WallIndex index(office.walls, 1.0);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> x(-2, 62), y(-2, 42), step(-3, 3);
  for (int i = 0; i < 20000; ++i) {
    const V a(x(rng), y(rng));
    const V b = a + V(step(rng), step(rng));
    int brute = 0;
    for (const Segment& w : office.walls) brute += SegmentsIntersect(a, b, w.a, w.b);
    ASSERT_EQ(index.CountCrossings(a, b), brute);
    ASSERT_EQ(index.Crosses(a, b), brute > 0);
    int near = 0;
    for (const Segment& w : office.walls) near += PointSegmentDistance(a, w.a, w.b) <= 2.0;
    ASSERT_EQ(index.CountNear(a, 2.0), near);
  }
  // Moves that end on (or a rounding error from) a wall: the clearance
  // field's shortcut must agree with the segment tests from either end.
  std::uniform_int_distribution<size_t> wall(0, office.walls.size() - 1);
  std::uniform_real_distribution<double> along(0, 1), offset(-2.5, 2.5);
  for (int i = 0; i < 20000; ++i) {
    const Segment& w = office.walls[wall(rng)];
    const V on = w.a + along(rng) * (w.b - w.a);
    const V a = on + V(offset(rng), offset(rng));
    for (const auto& [p, q] : {std::pair(a, on), std::pair(on, a)}) {
      bool brute = false;
      for (const Segment& s : office.walls) brute = brute || SegmentsIntersect(p, q, s.a, s.b);
      ASSERT_EQ(index.Crosses(p, q), brute) << p.transpose() << " -> " << q.transpose();
    }
  }
}

TEST(PathConstraintTest, Eq5PullsTowardsTheNearestPathDirection) {
  constexpr double d = kPi / 180;
  // A north-south corridor along x = 0 and an east-west one along y = 10.
  const PathConstraint pc({{V(0, 0), V(0, 20)}, {V(-10, 10), V(10, 10)}});
  auto apply = [&pc](double x, double y, double compass_rad) {
    return static_cast<double>(
        pc.Apply(static_cast<float>(x), static_cast<float>(y), static_cast<float>(compass_rad)));
  };
  // Float arithmetic (the filters' own): within 1e-4 deg.
  constexpr double kTolDeg = 1e-4;
  // Far from any path: unchanged.
  EXPECT_NEAR(apply(5, 2, 30 * d) / d, 30, kTolDeg);
  // On the N-S corridor, compass 10 deg: dtheta = 10, final = 0 + (20/180)*10 deg.
  EXPECT_NEAR(apply(0.5, 2, 10 * d) / d, 10.0 * 20 / 180, kTolDeg);
  // Walking south (compass 185 deg): the opposite direction (180) is used.
  EXPECT_NEAR(Wrap2Pi(apply(0.5, 2, 185 * d)) / d, 180 + 5.0 * 10 / 180, kTolDeg);
  // Wrap-around at 0/360: compass 355 deg -> -5 deg relative to north.
  EXPECT_NEAR(WrapPi(apply(0.5, 2, 355 * d)) / d, -5.0 * 10 / 180, kTolDeg);
  // At the crossing the direction nearest the compass wins: 80 deg -> east (90).
  EXPECT_NEAR(apply(0.2, 10.2, 80 * d) / d, 90 - 10.0 * 20 / 180, kTolDeg);
  // 45 deg between both: dtheta = 45, halfway.
  EXPECT_NEAR(apply(0.5, 2, 45 * d) / d, 22.5, kTolDeg);
  // Beyond the 1.5 m reach (cells are 0.5 m): unchanged.
  EXPECT_NEAR(apply(2.5, 2, 10 * d) / d, 10, kTolDeg);
}

// The inline rounding is std::nearbyint's (default rounding mode), bit for bit: halves go to the
// even neighbour, signs and zeros are kept, and huge values take the call.
TEST(PathConstraintTest, NearestIntegerIsNearbyint) {
  std::vector<float> values = {0.0f,       -0.0f, 0.5f,        1.5f,       2.5f,        -0.5f,
                               -1.5f,      -2.5f, 0.49999997f, 4194303.5f, -4194303.5f, 4194304.0f,
                               8388609.0f, 1e32f, -1e32f,      1e-30f};
  std::mt19937 gen(7);
  std::uniform_real_distribution<float> wide(-1e4f, 1e4f), narrow(-3.0f, 3.0f);
  for (int i = 0; i < 100000; ++i) values.push_back(i % 2 ? wide(gen) : narrow(gen));
  for (float v : values) {
    const float got = PathConstraint::NearestInteger(v), want = std::nearbyint(v);
    ASSERT_EQ(std::signbit(got), std::signbit(want)) << v;
    ASSERT_EQ(got, want) << v;
  }
}

}  // namespace
}  // namespace headway::map
