#include "core/map/extraction.h"

#include <cmath>

#include "core/geometry.h"
#include "gtest/gtest.h"
#include "opencv2/imgproc.hpp"

namespace headway::map {
namespace {

constexpr double kRes = 0.05;  // m/px

// A 60 x 40 m plan, occupied except for corridors of width_m drawn along
// the given centre lines (map metres).
FloorMap Plan(const std::vector<Segment>& corridors, double width_m) {
  FloorMap m;
  m.resolution_m = kRes;
  m.image =
      cv::Mat(static_cast<int>(40 / kRes), static_cast<int>(60 / kRes), CV_8UC1, cv::Scalar(0));
  for (const Segment& c : corridors) {
    auto px = [&](const Eigen::Vector2d& p) {
      return cv::Point(static_cast<int>(std::lround(p.x() / kRes - 0.5)),
                       static_cast<int>(std::lround(m.image.rows - p.y() / kRes - 0.5)));
    };
    cv::line(m.image, px(c.a), px(c.b), cv::Scalar(254), static_cast<int>(width_m / kRes));
  }
  return m;
}

// Each truth centre line must be matched by one extracted path: direction
// within 2 deg, end points within 2 px.
void ExpectPaths(const std::vector<Segment>& truth, const std::vector<Segment>& got) {
  for (const Segment& t : truth) {
    bool found = false;
    double best_end = 1e9, best_angle = 1e9;
    for (const Segment& g : got) {
      const double dt = HeadingOf(t.b.x() - t.a.x(), t.b.y() - t.a.y());
      const double dg = HeadingOf(g.b.x() - g.a.x(), g.b.y() - g.a.y());
      double angle = std::abs(WrapPi(dt - dg));
      angle = std::min(angle, kPi - angle) * kDegPerRad;
      const double end = std::min(std::max((g.a - t.a).norm(), (g.b - t.b).norm()),
                                  std::max((g.a - t.b).norm(), (g.b - t.a).norm())) /
                         kRes;
      if (angle < best_angle) {
        best_angle = angle;
        best_end = end;
      }
      if (angle <= 2.0 && end <= 2.0) found = true;
    }
    EXPECT_TRUE(found) << "corridor (" << t.a.transpose() << ") -> (" << t.b.transpose()
                       << "): best angle " << best_angle << " deg, end error " << best_end << " px";
  }
}

using V = Eigen::Vector2d;

TEST(ExtractionTest, CrossingCorridorsGiveOnePathEach) {
  const std::vector<Segment> truth = {{V(10, 20), V(50, 20)}, {V(30, 5), V(30, 35)}};
  auto e = ExtractWallsAndPaths(Plan(truth, 2.0));
  ASSERT_TRUE(e.ok()) << e.status();
  ExpectPaths(truth, e->paths);
  EXPECT_LE(e->paths.size(), 4u);
  EXPECT_GE(e->walls.size(), 8u);
}

TEST(ExtractionTest, LCornerAndDiagonalCorridors) {
  const std::vector<Segment> l = {{V(10, 10), V(40, 10)}, {V(40, 10), V(40, 30)}};
  auto e = ExtractWallsAndPaths(Plan(l, 2.0));
  ASSERT_TRUE(e.ok()) << e.status();
  ExpectPaths(l, e->paths);
  const std::vector<Segment> diag = {{V(10, 8), V(45, 30)}};
  auto d = ExtractWallsAndPaths(Plan(diag, 2.4));
  ASSERT_TRUE(d.ok()) << d.status();
  ExpectPaths(diag, d->paths);
}

TEST(ExtractionTest, EmptyMapsAreRefused) {
  FloorMap m;
  m.image = cv::Mat(100, 100, CV_8UC1, cv::Scalar(0));
  auto e = ExtractWallsAndPaths(m);
  ASSERT_FALSE(e.ok());
  EXPECT_NE(e.status().message().find("no free space"), std::string::npos);
  m.image = cv::Mat();
  EXPECT_FALSE(ExtractWallsAndPaths(m).ok());
}

TEST(ExtractionTest, MergeCollinearJoinsPiecesOfOneLine) {
  const std::vector<Segment> in = {
      {V(0, 0), V(10, 0)}, {V(10.5, 0.1), V(20, 0.1)}, {V(0, 5), V(10, 5)}};
  const auto out = MergeCollinear(in, 5 * kPi / 180, 0.5, 1.0);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_NEAR((out[0].b - out[0].a).norm(), 20.0, 0.2);
}

}  // namespace
}  // namespace headway::map
