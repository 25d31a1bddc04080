#include "core/map/floor_map.h"
#include "core/io/ilc_floor.h"

#include <filesystem>
#include <fstream>

#include "absl/strings/str_cat.h"

#include "core/io/ilc_reader.h"
#include "core/io/yaml.h"
#include "core/map/wall_index.h"
#include "core/sim/simulator.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "tests/test_util.h"

namespace headway::map {
namespace {

using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

TEST(YamlTest, ParsesBlocksFlowListsAndComments) {
  auto r = io::ParseYaml(
      "# c\nimage: a.png  # trailing\norigin: [1, -2.5, 0]\nnested:\n  list:\n    - [0, 1]\n"
      "    - [2, 3]\n  items:\n    - id: \"b 1\"\n      x: 4\n    - id: b2\n",
      "t.yaml");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->Find("image")->scalar, "a.png");
  EXPECT_EQ(r->Find("origin")->seq.size(), 3u);
  EXPECT_EQ(r->Find("origin")->seq[1].scalar, "-2.5");
  const io::YamlNode* nested = r->Find("nested");
  ASSERT_NE(nested, nullptr);
  EXPECT_EQ(nested->Find("list")->seq[1].seq[0].scalar, "2");
  EXPECT_EQ(nested->Find("items")->seq[0].Find("id")->scalar, "b 1");
  EXPECT_EQ(nested->Find("items")->seq[1].Find("id")->scalar, "b2");
}

// What the old subset reader refused and ROS tools write: anchors, aliases,
// flow mappings, folded scalars.
TEST(YamlTest, ReadsAnchorsAliasesAndFlowMappings) {
  auto r = io::ParseYaml(
      "defaults: &d {resolution: 0.05, origin: [0, 0, 0]}\nfloor: *d\nnote: >\n  two\n  lines\n",
      "t.yaml");
  ASSERT_TRUE(r.ok()) << r.status();
  ASSERT_NE(r->Find("floor"), nullptr);
  EXPECT_EQ(r->Find("floor")->Find("resolution")->scalar, "0.05");
  EXPECT_EQ(r->Find("floor")->Find("origin")->seq.size(), 3u);
  EXPECT_EQ(r->Find("note")->scalar, "two lines\n");
  EXPECT_EQ(r->Find("note")->line, 3);
}

TEST(YamlTest, ErrorsNameTheLine) {
  const struct {
    const char* text;
    const char* expect;
  } cases[] = {
      {"a: 1\n  b: 2\n", "t.yaml:2: illegal map value"},
      {"a: 1\na: 2\n", "t.yaml:2: duplicate key 'a'"},
      {"a: [1, 2\n", "end of sequence flow not found"},
      {"a: *nowhere\n", "t.yaml:1: the referenced anchor is not defined"},
      {"? [1, 2]\n: x\n", "t.yaml:1: keys must be plain values"},
  };
  for (const auto& c : cases) {
    auto r = io::ParseYaml(c.text, "t.yaml");
    ASSERT_FALSE(r.ok()) << c.text;
    EXPECT_NE(r.status().message().find(c.expect), std::string::npos) << r.status();
  }
}

TEST(YamlTest, DeepNestingIsRefusedAndManyKeysParse) {
  // 50,000 nested '[' overflowed the stack (issue 13, probe finding 14).
  auto flow = io::ParseYaml("a: " + std::string(50000, '[') + "\n", "deep.yaml");
  ASSERT_FALSE(flow.ok());
  EXPECT_NE(flow.status().message().find("nested deeper than 64"), std::string::npos)
      << flow.status();
  // Deeper than our limit, within yaml-cpp's.
  auto seventy =
      io::ParseYaml("a: " + std::string(70, '[') + std::string(70, ']') + "\n", "d.yaml");
  ASSERT_FALSE(seventy.ok());
  EXPECT_NE(seventy.status().message().find("d.yaml:1: nested deeper than 64"), std::string::npos)
      << seventy.status();
  // Aliases share one node in yaml-cpp but would be copied out: nine
  // aliases of nine aliases ... ten times over is 9^10 nodes.
  std::string bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n";
  for (char c = 'b', prev = 'a'; c <= 'k'; prev = c++) {
    bomb += absl::StrCat(std::string(1, c), ": &", std::string(1, c), " [");
    for (int i = 0; i < 9; ++i) bomb += absl::StrCat(i ? ", " : "", "*", std::string(1, prev));
    bomb += "]\n";
  }
  // Few nodes, but each alias copies a 1 MiB value out: 100 MiB.
  std::string big = "s: &s \"" + std::string(1 << 20, 'A') + "\"\nl: [";
  for (int i = 0; i < 100; ++i) big += i ? ", *s" : "*s";
  auto copied = io::ParseYaml(big + "]\n", "big.yaml");
  ASSERT_FALSE(copied.ok());
  EXPECT_NE(copied.status().message().find("MiB of keys and values"), std::string::npos)
      << copied.status();
  auto expanded = io::ParseYaml(bomb, "bomb.yaml");
  ASSERT_FALSE(expanded.ok());
  EXPECT_NE(expanded.status().message().find("more than 1000000 nodes"), std::string::npos)
      << expanded.status();
  std::string blocks;
  for (int i = 0; i < 5000; ++i) blocks += std::string(i, ' ') + "k:\n";
  auto indented = io::ParseYaml(blocks, "deep.yaml");
  ASSERT_FALSE(indented.ok());
  EXPECT_NE(indented.status().message().find("nested deeper than 64"), std::string::npos);
  // 300,000 keys took over 60 s with a quadratic duplicate check.
  std::string keys;
  for (int i = 0; i < 300000; ++i) keys += absl::StrCat("k", i, ": ", i, "\n");
  auto many = io::ParseYaml(keys, "many.yaml");
  ASSERT_TRUE(many.ok()) << many.status();
  EXPECT_EQ(many->map.size(), 300000u);
  auto dup = io::ParseYaml(keys + "k7: 0\n", "many.yaml");
  EXPECT_NE(dup.status().message().find("many.yaml:300001: duplicate key 'k7'"), std::string::npos);
}

TEST(FloorMapTest, HugeImagesAreRefusedBeforeDecoding) {
  // A 948 KB PNG declaring 30000 x 30000 pixels took 6 GB to decode.
  const std::string dir = ScratchDir();
  std::vector<uchar> png;
  ASSERT_TRUE(cv::imencode(".png", cv::Mat(10, 10, CV_8UC1, cv::Scalar(254)), png));
  const unsigned char big[8] = {0, 0, 0x75, 0x30, 0, 0, 0x75, 0x30};  // 30000 x 30000
  std::copy(big, big + 8, png.begin() + 16);
  WriteFile(dir + "/big.png", std::string(png.begin(), png.end()));
  WriteFile(dir + "/big.pgm", "P5\n# a comment\n30000 30000\n255\n");
  for (const char* image : {"big.png", "big.pgm"}) {
    WriteFile(dir + "/m.yaml", absl::StrCat("image: ", image, "\nresolution: 0.05\n"));
    auto m = LoadFloorMap(dir + "/m.yaml");
    ASSERT_FALSE(m.ok()) << image;
    EXPECT_NE(m.status().message().find("declares 30000 x 30000 pixels; at most 100000000"),
              std::string::npos)
        << m.status();
  }
}

// Walls in UTM beside an image in local metres: the grids a map's context
// builds over that span would take gigabytes (and the start minutes); the
// descriptor is refused, saying why.
TEST(FloorMapTest, AFloorSpanningKilometresIsRefused) {
  const std::string dir = ScratchDir();
  std::vector<uchar> png;
  ASSERT_TRUE(cv::imencode(".png", cv::Mat(40, 60, CV_8UC1, cv::Scalar(254)), png));
  WriteFile(dir + "/ok.png", std::string(png.begin(), png.end()));
  WriteFile(dir + "/m.yaml",
            "image: ok.png\nresolution: 1\nheadway:\n  walls:\n    - [0, 0, 60, 0]\n"
            "    - [500000, 5400000, 500010, 5400000]\n");
  auto m = LoadFloorMap(dir + "/m.yaml");
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("m.yaml: the image, walls, paths, beacons, transitions and "
                                      "start poses span 500010 x 5400000 m"),
            std::string::npos)
      << m.status();
  EXPECT_NE(m.status().message().find("at most 2000 m on a side"), std::string::npos);
  // 1.9 km of corridor is a floor.
  WriteFile(dir + "/m.yaml",
            "image: ok.png\nresolution: 1\nheadway:\n  walls:\n    - [0, 0, 1900, 0]\n");
  EXPECT_TRUE(LoadFloorMap(dir + "/m.yaml").ok());
}

// A beacon without a floor is on the map's: fixes take ranges to another
// floor's beacons as slant ranges, so the default matters.
TEST(FloorMapTest, ABeaconWithoutAFloorIsOnTheMapsFloor) {
  const std::string dir = ScratchDir();
  std::vector<uchar> png;
  ASSERT_TRUE(cv::imencode(".png", cv::Mat(10, 10, CV_8UC1, cv::Scalar(254)), png));
  WriteFile(dir + "/f.png", std::string(png.begin(), png.end()));
  WriteFile(dir + "/m.yaml",
            "image: f.png\nresolution: 0.1\nheadway:\n  floor: 2\n  beacons:\n"
            "    - id: a\n      x: 1\n      y: 1\n"
            "    - id: b\n      x: 2\n      y: 2\n      floor: 0\n");
  auto m = LoadFloorMap(dir + "/m.yaml");
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->beacons.size(), 2u);
  EXPECT_EQ(m->beacons[0].floor, 2);
  EXPECT_EQ(m->beacons[1].floor, 0);
}

TEST(FloorMapTest, OfficeRoundTripsThroughItsDescriptor) {
  const std::string dir = ScratchDir();
  const FloorMap office = sim::OfficeFloorMap(0.05);
  ASSERT_TRUE(SaveFloorMap(office, dir + "/office.yaml", true).ok());
  auto m = LoadFloorMap(dir + "/office.yaml");
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ(m->id, "office");
  EXPECT_EQ(m->walls.size(), office.walls.size());
  EXPECT_EQ(m->paths.size(), office.paths.size());
  ASSERT_EQ(m->beacons.size(), office.beacons.size());
  EXPECT_EQ(m->beacons[3].id, office.beacons[3].id);
  EXPECT_DOUBLE_EQ(m->beacons[3].xy_m.x(), office.beacons[3].xy_m.x());
  EXPECT_DOUBLE_EQ(m->declination_deg, -5.6);
  EXPECT_EQ(m->image.cols, 1200);
  EXPECT_NEAR(m->width_m(), 60.0, 1e-9);
  // Corridor centres are free, wall pixels occupied.
  EXPECT_TRUE(m->IsFree(Eigen::Vector2d(15, 5)));
  EXPECT_GT(m->Occupancy(Eigen::Vector2d(15, 3.8)), m->occupied_thresh);
  EXPECT_LT(m->Occupancy(Eigen::Vector2d(-1, 5)), 0);  // outside
  EXPECT_TRUE(m->venue.empty());
  EXPECT_TRUE(m->transitions.empty());
}

TEST(FloorMapTest, AVenuesLevelKeepsItsVenueAndTransitions) {
  const std::string dir = ScratchDir();
  FloorMap level = sim::OfficeFloorMap(0.1);
  level.id = "hq_L1";
  level.floor = 1;
  level.venue = "hq";
  level.transitions = {{Eigen::Vector2d(18, 7), "stairs", "U1-stairs"},
                       {Eigen::Vector2d(30.5, 12), "", ""}};
  ASSERT_TRUE(SaveFloorMap(level, dir + "/hq_L1.yaml", true).ok());
  auto m = LoadFloorMap(dir + "/hq_L1.yaml");
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ(m->venue, "hq");
  EXPECT_EQ(m->floor, 1);
  ASSERT_EQ(m->transitions.size(), 2u);
  EXPECT_EQ(m->transitions[0].kind, "stairs");
  EXPECT_EQ(m->transitions[0].id, "U1-stairs");
  EXPECT_EQ(m->transitions[0].xy_m, Eigen::Vector2d(18, 7));
  EXPECT_EQ(m->transitions[1].kind, "");
  EXPECT_EQ(m->transitions[1].xy_m, Eigen::Vector2d(30.5, 12));
}

TEST(FloorMapTest, ShippedOfficeMapMatchesTheSimulator) {
  auto m = LoadFloorMap(std::string(HEADWAY_SOURCE_DIR) + "/maps/office.yaml");
  ASSERT_TRUE(m.ok()) << m.status();
  // Every simulated truth position lies in free space of the shipped image.
  sim::SimOptions o;
  o.duration_s = 200;
  o.random_route = true;
  sim::Simulator sim(o);
  sim::SimEvent e;
  int n = 0, free = 0;
  while (sim.Next(&e)) {
    if (const auto* p = std::get_if<PoseTruth>(&e)) {
      ++n;
      free += m->IsFree(p->position_m.head<2>());
    }
  }
  EXPECT_EQ(free, n);
  EXPECT_EQ(m->walls.size(), sim::BuiltInOffice().walls.size());
}

TEST(FloorMapTest, RosMapsLoad) {
  HEADWAY_REQUIRE_DATA("maps", root);
  for (const char* name : {"willow-full.yaml", "lse_arena.yaml"}) {
    auto m = LoadFloorMap(root + "/" + name);
    ASSERT_TRUE(m.ok()) << m.status();
    EXPECT_GT(m->image.cols, 50);
    std::printf("%s: %d x %d px, %.1f x %.1f m\n", name, m->image.cols, m->image.rows, m->width_m(),
                m->height_m());
  }
}

TEST(FloorMapTest, IlcFloorsImportWithWaypointsInTheAccessibleArea) {
  HEADWAY_REQUIRE_DATA("ilc2020", root);
  int floors = 0, waypoints = 0, free = 0;
  for (const auto& e : std::filesystem::recursive_directory_iterator(root)) {
    if (e.path().filename() != "floor_info.json") continue;
    const std::string dir = e.path().parent_path().string();
    auto m = io::ImportIlcFloor(dir);
    ASSERT_TRUE(m.ok()) << m.status();
    EXPECT_GT(m->walls.size(), 100u);
    // The corridor axes, and no short spur.
    EXPECT_GT(m->paths.size(), 0u) << dir;
    for (const Segment& p : m->paths) EXPECT_GE((p.b - p.a).norm(), io::kIlcMinPathLengthM);
    // Round trip through the descriptor.
    const std::string out = ::headway::testing::ScratchDir() + "/floor.yaml";
    ASSERT_TRUE(SaveFloorMap(*m, out, true).ok());
    auto back = LoadFloorMap(out);
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(back->walls.size(), m->walls.size());
    for (const auto& t : std::filesystem::directory_iterator(dir + "/path_data_files")) {
      auto wps = io::ReadIlcWaypoints(t.path().string());
      ASSERT_TRUE(wps.ok());
      for (const auto& w : *wps) {
        ++waypoints;
        free += back->IsFree(Eigen::Vector2d(w.x_m, w.y_m));
      }
    }
    ++floors;
  }
  std::printf("ILC: %d floors, %d of %d waypoints in the accessible area\n", floors, free,
              waypoints);
  EXPECT_GT(floors, 0);
  EXPECT_GT(static_cast<double>(free) / waypoints, 0.9);
}

// A floor needs its polygons (georef.json is optional: without it they are
// placed by the Web Mercator extent), in lon/lat degrees.
TEST(FloorMapTest, IlcImportNeedsTheFloorPolygons) {
  const std::string dir = ScratchDir();
  WriteFile(dir + "/floor_info.json", "{\"map_info\": {\"height\": 10, \"width\": 20}}");
  cv::imwrite(dir + "/floor_image.png", cv::Mat(10, 20, CV_8UC3, cv::Scalar(255, 255, 255)));
  auto m = io::ImportIlcFloor(dir);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("need geojson_map.json"), std::string::npos) << m.status();
  WriteFile(dir + "/geojson_map.json",
            R"({"features": [{"geometry": {"type": "Polygon",
                "coordinates": [[[500, 10], [501, 10], [501, 11], [500, 10]]]}}]})");
  m = io::ImportIlcFloor(dir);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("not lon/lat"), std::string::npos) << m.status();
  // A degenerate box cannot be scaled to the floor's extent.
  WriteFile(dir + "/geojson_map.json",
            R"({"features": [{"geometry": {"type": "Polygon",
                "coordinates": [[[120, 30], [120, 30], [120, 30]]]}}]})");
  m = io::ImportIlcFloor(dir);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("less than a metre"), std::string::npos) << m.status();
}

TEST(FloorMapTest, GeoJsonWallsLoadAndBadGeometryIsExplained) {
  const std::string dir = ScratchDir();
  WriteFile(dir + "/walls.geojson",
            R"({"type": "FeatureCollection", "features": [
  {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [10, 0], [10, 5]]}},
  {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[2, 2], [4, 2], [4, 4], [2, 4], [2, 2]]]}}]})");
  auto w = ReadGeoJsonSegments(dir + "/walls.geojson");
  ASSERT_TRUE(w.ok()) << w.status();
  EXPECT_EQ(w->size(), 6u);
  // Referenced from a descriptor.
  cv::imwrite(dir + "/ok.png", cv::Mat(10, 10, CV_8UC1, cv::Scalar(254)));
  WriteFile(dir + "/m.yaml",
            "image: ok.png\nresolution: 1\nheadway:\n  walls_geojson: walls.geojson\n"
            "  paths_geojson: walls.geojson\n");
  auto m = LoadFloorMap(dir + "/m.yaml");
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ(m->walls.size(), 6u);
  EXPECT_EQ(m->paths.size(), 6u);
  const struct {
    const char* json;
    const char* expect;
  } cases[] = {
      {R"({"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Polygon",
        "coordinates": [[[0, 0], [4, 4], [4, 0], [0, 4], [0, 0]]]}}]})",
       "feature 0: self-intersecting polygon"},
      {R"({"type": "FeatureCollection", "features": []})", "no walls"},
      {R"({"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [1, 2]}}]})",
       "carries no walls"},
      {R"({"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[1, "a"]]}}]})",
       "not [x, y]"},
      {R"({"features": 3})", "not a GeoJSON FeatureCollection"},
      {"{not json", "invalid JSON"},
  };
  for (const auto& c : cases) {
    WriteFile(dir + "/bad.geojson", c.json);
    auto r = ReadGeoJsonSegments(dir + "/bad.geojson");
    ASSERT_FALSE(r.ok()) << c.json;
    EXPECT_NE(r.status().message().find(c.expect), std::string::npos) << r.status();
  }
  // One ring of 30,000 points: its self-crossing test alone was 4.5e8
  // segment pairs (100,000 points, well under the JSON size cap: 5e9).
  std::string ring = "[[0, 0]";
  for (int k = 1; k < 30'000; ++k) absl::StrAppend(&ring, ", [", k * 0.001, ", ", k % 2, "]");
  absl::StrAppend(&ring, ", [0, 0]]");
  WriteFile(dir + "/long.geojson",
            absl::StrCat(R"({"type": "FeatureCollection", "features": [{"type": "Feature",)"
                         R"( "geometry": {"type": "Polygon", "coordinates": [)",
                         ring, "]}}]}"));
  auto r = ReadGeoJsonSegments(dir + "/long.geojson");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("a polygon ring of 30001 points (at most 20000)"),
            std::string::npos)
      << r.status();
}

TEST(FloorMapTest, BadDescriptorsAreExplained) {
  const std::string dir = ScratchDir();
  cv::imwrite(dir + "/ok.png", cv::Mat(10, 10, CV_8UC1, cv::Scalar(254)));
  cv::imwrite(dir + "/tiny.png", cv::Mat(1, 1, CV_8UC1, cv::Scalar(254)));
  WriteFile(dir + "/notimage.png", "this is text, not a PNG");
  // Made OpenCV's PGM decoder throw, which ended the program (fuzz_map_image).
  WriteFile(dir + "/throws.pgm", "P2\n\n\n\n\n\n2\n\n\n2222222\n\n\n2\n\n\n222222\nl");
  const struct {
    const char* yaml;
    const char* expect;
  } cases[] = {
      {"resolution: 0.1\n", "missing 'image'"},
      {"image: missing.png\nresolution: 0.1\n", "m.yaml:1: image 'missing.png' not found"},
      {"image: ok.png\n", "missing 'resolution'"},
      {"image: ok.png\nresolution: -1\n", "m.yaml:2: resolution must be in"},
      {"image: ok.png\nresolution: abc\n", "m.yaml:2: resolution: expected a number"},
      {"image: notimage.png\nresolution: 0.1\n",
       "m.yaml:1: 'notimage.png' is not a readable image"},
      {"image: tiny.png\nresolution: 0.1\n", "the image is empty"},
      {"image: throws.pgm\nresolution: 0.1\n", "m.yaml:1: 'throws.pgm' is not a readable image"},
      {"image: ok.png\nresolution: 0.1\norigin: [0, 0, 0.5]\n", "origin yaw must be 0"},
      {"image: ok.png\nresolution: 0.1\nfree_thresh: 0.9\n", "free_thresh < occupied_thresh"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  walls:\n    - [0, 1, 2]\n",
       "m.yaml:5: walls: each entry"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  beacons:\n    - id: b\n",
       "beacons: each needs id, x, y"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  transitions:\n    - kind: stairs\n",
       "m.yaml:5: transitions: each needs x, y"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  transitions:\n    - x: 1\n      y: up\n",
       "y: expected a number"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  floor: 1e300\n",
       "m.yaml:4: floor: expected an integer in [-1000, 1000]"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  floor: 1.5\n", "floor: expected an integer"},
      {"image: ok.png\nresolution: 0.1\nheadway:\n  beacons:\n    - id: b\n      x: 1\n"
       "      y: 1\n      floor: -3000000000\n",
       "m.yaml:8: floor: expected an integer in [-1000, 1000]"},
      {"- just\n- a list\n", "not a map descriptor"},
  };
  for (const auto& c : cases) {
    WriteFile(dir + "/m.yaml", c.yaml);
    auto m = LoadFloorMap(dir + "/m.yaml");
    ASSERT_FALSE(m.ok()) << c.yaml;
    EXPECT_NE(m.status().message().find(c.expect), std::string::npos)
        << c.yaml << " -> " << m.status();
  }
}

}  // namespace
}  // namespace headway::map
