#include "core/io/imdf.h"

#include <filesystem>

#include "core/filter/filter.h"
#include "core/io/json.h"
#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

namespace fs = std::filesystem;

const std::string kVenue = std::string(HEADWAY_SOURCE_DIR) + "/tests/core/io/testdata/imdf_venue";

TEST(ImdfTest, LevelsBecomeFloorsWithDoorsInTheirWalls) {
  absl::StatusOr<ImdfVenue> v = ImportImdf(kVenue);
  ASSERT_TRUE(v.ok()) << v.status();
  EXPECT_EQ(v->name, "Test Venue");
  EXPECT_NEAR(v->origin_lat_deg, 49.46, 1e-9);  // the anchor
  EXPECT_NEAR(v->origin_lon_deg, 11.11, 1e-9);
  ASSERT_EQ(v->floors.size(), 2u);
  const map::FloorMap& ground = v->floors[0];
  EXPECT_EQ(ground.id, "Test_Venue_L0");
  EXPECT_EQ(ground.floor, 0);
  EXPECT_EQ(v->floors[1].floor, 1);
  // Corridor and room are free; the shaft, the desk and outside are not.
  EXPECT_TRUE(ground.IsFree({10, 2}));
  EXPECT_TRUE(ground.IsFree({2, 5.5}));
  EXPECT_FALSE(ground.IsFree({14, 7}));
  EXPECT_FALSE(ground.IsFree({4, 7.5}));
  EXPECT_FALSE(ground.IsFree({25, 5}));
  // Walls where the units meet, except at the doors.
  const filter::MapContext g(ground);
  EXPECT_FALSE(g.walls.Crosses({5.5, 3}, {5.5, 5}));  // the room's door
  EXPECT_TRUE(g.walls.Crosses({8, 3}, {8, 5}));
  EXPECT_FALSE(g.walls.Crosses({18, 3}, {18, 5}));       // the stairs' opening
  EXPECT_TRUE(g.walls.Crosses({15, 3}, {15, 5}));        // the shaft
  EXPECT_TRUE(g.walls.Crosses({3.5, 6.5}, {4.5, 7.5}));  // into the desk
  const filter::MapContext first(v->floors[1]);
  EXPECT_FALSE(first.walls.Crosses({15, 5}, {17, 5}));
  EXPECT_TRUE(first.walls.Crosses({15, 8}, {17, 8}));
  EXPECT_EQ(v->openings, 3);
  EXPECT_EQ(v->openings_off_walls, 0);
  // Along y = 4 m the corridor's edge, the room's, the shaft's and the
  // stairs' overlap: once each stretch, 20 m less the two doors (1 + 2 m).
  double along_y4 = 0;
  for (const map::Segment& w : ground.walls) {
    if (std::abs(w.a.y() - 4) < 0.05 && std::abs(w.b.y() - 4) < 0.05)
      along_y4 += (w.b - w.a).norm();
  }
  EXPECT_NEAR(along_y4, 17.0, 0.01);
  // Cells match the map's pixel convention: free up to the unit's edge, not
  // a pixel past it (the shaft starts at x = 12 m).
  EXPECT_TRUE(ground.IsFree({11.95, 7}));
  EXPECT_FALSE(ground.IsFree({12.05, 7}));
  // Paths: the free area's skeleton, inside the free area.
  ASSERT_FALSE(ground.paths.empty());
  for (const map::Segment& p : ground.paths) {
    EXPECT_TRUE(ground.IsFree((p.a + p.b) / 2)) << p.a.transpose() << " " << p.b.transpose();
  }
  // Each level's map is one of the venue's levels and lists its own stairs,
  // where they are.
  for (const map::FloorMap& level : v->floors) {
    EXPECT_FALSE(level.venue.empty());
    EXPECT_EQ(level.venue, v->floors.front().venue);
    ASSERT_EQ(level.transitions.size(), 1u) << level.id;
    EXPECT_EQ(level.transitions[0].kind, "stairs");
    EXPECT_FALSE(level.transitions[0].id.empty());
  }
  EXPECT_EQ(v->floors[0].floor, 0);
  EXPECT_NEAR((v->floors[0].transitions[0].xy_m - Eigen::Vector2d(18, 7)).norm(), 0.0, 0.05);
  EXPECT_EQ(v->floors[1].floor, 1);
  EXPECT_NEAR((v->floors[1].transitions[0].xy_m - Eigen::Vector2d(18, 5)).norm(), 0.0, 0.05);
}

TEST(ImdfTest, BrokenVenuesAreRefusedByName) {
  const std::string dir = ::headway::testing::ScratchDir();
  auto copy = [&](const std::string& sub) {
    fs::create_directories(dir + "/" + sub);
    for (const auto& e : fs::directory_iterator(kVenue))
      fs::copy_file(e.path(), dir + "/" + sub + "/" + e.path().filename().string());
    return dir + "/" + sub;
  };
  const std::string missing = copy("missing");
  fs::remove(missing + "/unit.geojson");
  absl::StatusOr<ImdfVenue> v = ImportImdf(missing);
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.status().message().find("unit.geojson: missing"), std::string::npos) << v.status();

  const std::string orphan = copy("orphan");
  ::headway::testing::WriteFile(
      orphan + "/opening.geojson",
      R"({"type":"FeatureCollection","features":[{"id":"O9","type":"Feature",)"
      R"("properties":{"category":"pedestrian","level_id":"L7"},)"
      R"("geometry":{"type":"LineString","coordinates":[[11.11,49.46],[11.1101,49.46]]}}]})");
  v = ImportImdf(orphan);
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.status().message().find("'O9' names level_id 'L7'"), std::string::npos) << v.status();

  const std::string bad = copy("bad");
  ::headway::testing::WriteFile(
      bad + "/fixture.geojson",
      R"({"type":"FeatureCollection","features":[{"id":"F9","type":"Feature",)"
      R"("properties":{"level_id":"L0"},)"
      R"("geometry":{"type":"Polygon","coordinates":[[[11.11,95],[11.1101,49.46],[11.11,49.46]]]}}]})");
  v = ImportImdf(bad);
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.status().message().find("fixture.geojson: feature 0"), std::string::npos)
      << v.status();

  const std::string lines = copy("lines");
  ::headway::testing::WriteFile(
      lines + "/unit.geojson",
      R"({"type":"FeatureCollection","features":[{"id":"U9","type":"Feature",)"
      R"("properties":{"category":"room","level_id":"L0"},)"
      R"("geometry":{"type":"LineString","coordinates":[]}}]})");
  v = ImportImdf(lines);
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.status().message().find("'U9' has a LineString geometry"), std::string::npos)
      << v.status();

  const std::string twice = copy("twice");
  absl::StatusOr<JsonValue> levels = ReadJsonFile(twice + "/level.geojson");
  ASSERT_TRUE(levels.ok());
  std::string text = *ReadFileToString(twice + "/level.geojson", 1 << 20);
  const size_t at = text.find("\"ordinal\": 1");
  ASSERT_NE(at, std::string::npos);
  text.replace(at, 12, "\"ordinal\": 0");
  ::headway::testing::WriteFile(twice + "/level.geojson", text);
  v = ImportImdf(twice);
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.status().message().find("two levels with ordinal 0"), std::string::npos)
      << v.status();
}

}  // namespace
}  // namespace headway::io
