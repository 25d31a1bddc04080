#include "core/map/geo.h"

#include <cmath>

#include "gtest/gtest.h"

namespace headway::map {
namespace {

TEST(LocalTangentPlaneTest, OneDegreeMatchesTheEllipsoidsRadiiAt45Degrees) {
  // WGS84 at 45 deg, from the standard series for the length of a degree
  // (111132.954 - 559.822 cos 2phi + 1.175 cos 4phi for latitude,
  // 111412.84 cos phi - 93.5 cos 3phi + 0.118 cos 5phi for longitude):
  // 111,131.78 m and 78,846.33 m.
  const LocalTangentPlane frame(45.0, 7.0);
  EXPECT_NEAR(frame.ToLocal(45.001, 7.0).y(), 111.13178, 1e-3);
  EXPECT_NEAR(frame.ToLocal(45.0, 7.001).x(), 78.84633, 1e-3);
  EXPECT_NEAR(frame.ToLocal(45.0, 7.0).norm(), 0.0, 1e-9);
}

TEST(LocalTangentPlaneTest, EastAndNorthHaveTheirSigns) {
  const LocalTangentPlane frame(49.4611, 11.1111);
  const Eigen::Vector2d ne = frame.ToLocal(49.4612, 11.1112);
  EXPECT_GT(ne.x(), 0);
  EXPECT_GT(ne.y(), 0);
  const Eigen::Vector2d sw = frame.ToLocal(49.4610, 11.1110);
  EXPECT_LT(sw.x(), 0);
  EXPECT_LT(sw.y(), 0);
}

TEST(LocalTangentPlaneTest, RoundTripsAndWrapsTheAntimeridian) {
  const LocalTangentPlane frame(-33.9, 179.9995);
  const Eigen::Vector2d p = frame.ToLocal(-33.9001, -179.9995);  // 0.001 deg east, across 180
  EXPECT_GT(p.x(), 90);
  EXPECT_LT(p.x(), 95);
  const Eigen::Vector2d back = frame.ToWgs84(p);
  EXPECT_NEAR(back.x(), -33.9001, 1e-12);
  EXPECT_NEAR(back.y(), -179.9995, 1e-9);
  const LocalTangentPlane nuremberg(49.46115181, 11.11114911);
  const Eigen::Vector2d q(123.4, -56.7);
  EXPECT_NEAR((nuremberg.ToLocal(nuremberg.ToWgs84(q).x(), nuremberg.ToWgs84(q).y()) - q).norm(),
              0.0, 1e-6);
}

TEST(LocalTangentPlaneTest, RefusesOriginsItCannotServe) {
  std::string error;
  EXPECT_TRUE(LocalTangentPlane::IsValidOrigin(49.5, 11.1, &error));
  EXPECT_FALSE(LocalTangentPlane::IsValidOrigin(89.5, 0, &error));
  EXPECT_NE(error.find("latitude"), std::string::npos);
  EXPECT_FALSE(LocalTangentPlane::IsValidOrigin(0, 181, &error));
  EXPECT_FALSE(LocalTangentPlane::IsValidOrigin(std::nan(""), 0, &error));
}

}  // namespace
}  // namespace headway::map
