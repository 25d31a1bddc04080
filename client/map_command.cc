// headway map office | info | render | import-ilc | import-imdf | build: the
// map descriptors.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>

#include "absl/flags/flag.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/cli_flags.h"
#include "client/commands.h"
#include "core/eval/accuracy.h"
#include "core/geometry.h"
#include "core/io/ilc_floor.h"
#include "core/io/imdf.h"
#include "core/map/extraction.h"
#include "core/map/floor_map.h"
#include "core/radio/ipin_survey.h"
#include "core/sim/office.h"
#include "opencv2/imgcodecs.hpp"

ABSL_FLAG(std::string, map_office_o, "maps/office.yaml",
          "descriptor to write (the image goes beside it as office.png)");
ABSL_FLAG(double, map_office_resolution, 0.05, "metres per pixel");
ABSL_FLAG(std::string, map_render_o, "", "PNG to write");
ABSL_FLAG(double, map_render_px_per_m, 10, "output pixels per metre");
ABSL_FLAG(std::string, map_import_ilc_o, "", "descriptor to write (the image goes beside it)");
ABSL_FLAG(double, map_import_ilc_resolution, 0.1, "metres per pixel of the generated image");
ABSL_FLAG(double, map_import_ilc_declination_deg, std::nan(""),
          "the site's magnetic declination, deg east (default: from the floor's survey walks,\n"
          "path_data_files: where their waypoint legs put magnetic north against our AHRS)");
ABSL_FLAG(std::string, map_import_imdf_o, "",
          "folder to write one descriptor and image per level into (created if absent)");
ABSL_FLAG(double, map_import_imdf_resolution, 0.1, "metres per pixel of the generated images");
ABSL_FLAG(bool, map_import_imdf_paths, true, "extract accessible paths (the free area's skeleton)");
ABSL_FLAG(std::string, map_build_o, "", "descriptor to write (the image goes beside it)");
ABSL_FLAG(double, map_build_open, headway::map::ExtractionSettings().open_m,
          "opening size (removes free specks), m");
ABSL_FLAG(double, map_build_close, headway::map::ExtractionSettings().close_m,
          "closing size (fills occupied specks; erases thinner walls), m");
ABSL_FLAG(double, map_build_min_path, headway::map::ExtractionSettings().min_path_length_m,
          "shortest path kept, m");
ABSL_FLAG(double, map_build_min_wall, headway::map::ExtractionSettings().min_wall_length_m,
          "shortest wall kept, m");
ABSL_FLAG(double, map_build_gap, headway::map::ExtractionSettings().hough_gap_m,
          "gaps bridged along a line, m");
ABSL_FLAG(bool, map_build_replace, false, "replace the input's walls and paths");
ABSL_FLAG(std::string, map_beacons_survey, "",
          "folder of IPIN survey logfiles (*.txt with POSI landmarks and BLE4 lines) and the\n"
          "venue's BLE_Locations.csv");
ABSL_FLAG(std::string, map_beacons_sites, "",
          "the beacons' listed positions (IPIN's BLE_Locations.csv: bleID,Lat,Lon,floor);\n"
          "default: the first BLE_Locations.csv below --survey");
ABSL_FLAG(std::string, map_beacons_origin, "",
          "LAT,LON of the map's origin (its frame is east-north metres from there); default:\n"
          "the survey's first landmark");
ABSL_FLAG(std::string, map_beacons_o, "", "descriptor to write (may be the input)");

namespace headway::cli {
namespace {

int Fail(const char* cmd, const absl::Status& s, int code) {
  std::fprintf(stderr, "headway map %s: %s\n", cmd, std::string(s.message()).c_str());
  return code;
}

int Office(int argc, char** argv) {
  const Subcommand cmd{
      "headway map office", "map_office_",
      "Writes the simulator's office floor as a map (descriptor + PNG beside it): the map\n"
      "the project ships in maps/ and the demo uses."};
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 3)) return *code;
  const std::string out = absl::GetFlag(FLAGS_map_office_o);
  const double resolution = absl::GetFlag(FLAGS_map_office_resolution);
  if (!(resolution >= 0.01 && resolution <= 1)) {
    return Fail("office", absl::InvalidArgumentError("--resolution must be in [0.01, 1] m/px"),
                kExitUsage);
  }
  const map::FloorMap m = sim::OfficeFloorMap(resolution);
  if (absl::Status s = map::SaveFloorMap(m, out, /*write_image=*/true); !s.ok()) {
    return Fail("office", s, kExitFailure);
  }
  std::printf("wrote %s: %d x %d px, %zu walls, %zu paths, %zu beacons\n", out.c_str(),
              m.image.cols, m.image.rows, m.walls.size(), m.paths.size(), m.beacons.size());
  return kExitOk;
}

int Info(int argc, char** argv, bool render) {
  const Subcommand cmd =
      render ? Subcommand{"headway map render",
                          "map_render_",
                          "Draws a map (image, walls, paths with directions, beacons) into a PNG.",
                          {"o"}}
             : Subcommand{"headway map info", "map_info_",
                          "Loads a map descriptor (headway or ROS map_server) and prints what it "
                          "holds."};
  if (std::optional<int> code = NeedArgument(
          cmd, argc, argv,
          render ? "headway map render MAP.yaml -o OUT.png" : "headway map info MAP.yaml"))
    return *code;
  const std::string path = argv[3];
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 4)) return *code;
  const std::string out = absl::GetFlag(FLAGS_map_render_o);
  const double px_per_m = absl::GetFlag(FLAGS_map_render_px_per_m);
  absl::StatusOr<map::FloorMap> m = map::LoadFloorMap(path);
  if (!m.ok()) return Fail(render ? "render" : "info", m.status(), kExitFailure);
  if (!render) {
    std::printf(
        "%s: id %s floor %d, %d x %d px at %g m/px = %.1f x %.1f m, %zu walls, %zu paths, "
        "%zu beacons, %zu initial poses\n",
        path.c_str(), m->id.c_str(), m->floor, m->image.cols, m->image.rows, m->resolution_m,
        m->width_m(), m->height_m(), m->walls.size(), m->paths.size(), m->beacons.size(),
        m->initial_poses.size());
    return kExitOk;
  }
  if (!(px_per_m > 0 && px_per_m <= 200)) {
    return Fail("render", absl::InvalidArgumentError("--px-per-m must be in (0, 200]"), kExitUsage);
  }
  if (!cv::imwrite(out, map::RenderFloorMap(*m, px_per_m))) {
    return Fail("render", absl::PermissionDeniedError(out + ": cannot write"), kExitFailure);
  }
  std::printf("wrote %s\n", out.c_str());
  return kExitOk;
}

int ImportIlc(int argc, char** argv) {
  const Subcommand cmd{
      "headway map import-ilc",
      "map_import_ilc_",
      "Turns an Indoor Location Competition floor folder (floor_info.json, geojson_map.json,\n"
      "georef.json) into a map: walls from the shop and outline polygons, an occupancy\n"
      "image (free inside the outline, occupied inside shops), and magnetic north from the\n"
      "floor's survey walks (path_data_files) unless --declination-deg gives it.",
      {"o"}};
  if (std::optional<int> code =
          NeedArgument(cmd, argc, argv, "headway map import-ilc FLOOR_DIR -o OUT.yaml"))
    return *code;
  const std::string dir = argv[3];
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 4)) return *code;
  const std::string out = absl::GetFlag(FLAGS_map_import_ilc_o);
  const double resolution = absl::GetFlag(FLAGS_map_import_ilc_resolution);
  const double declination = absl::GetFlag(FLAGS_map_import_ilc_declination_deg);
  if (!std::isnan(declination) && !(std::abs(declination) <= 180)) {
    return Fail("import-ilc",
                absl::InvalidArgumentError(absl::StrCat("--declination-deg ", declination,
                                                        ": must be in [-180, 180] deg")),
                kExitUsage);
  }
  absl::StatusOr<map::FloorMap> m = io::ImportIlcFloor(dir, resolution);
  if (!m.ok()) return Fail("import-ilc", m.status(), kExitFailure);
  // Map heading = magnetic + declination + north rotation (georef.json).
  if (!std::isnan(declination)) {
    m->declination_deg = declination;
  } else if (absl::StatusOr<eval::IlcSurveyNorth> north = eval::SurveyNorthOfIlcFloor(dir);
             north.ok() && std::isfinite(north->map_from_magnetic_deg)) {
    m->declination_deg =
        WrapPi((north->map_from_magnetic_deg - m->north_rotation_deg) / kDegPerRad) * kDegPerRad;
    std::printf("declination %.1f deg from %lld legs of %lld survey walks\n", m->declination_deg,
                static_cast<long long>(north->legs), static_cast<long long>(north->traces));
  } else {
    std::fprintf(stderr,
                 "import-ilc: warning: no declination (%s); 0 written, pass --declination-deg\n",
                 north.ok() ? absl::StrCat("only ", north->legs, " survey legs").c_str()
                            : std::string(north.status().message()).c_str());
  }
  if (absl::Status s = map::SaveFloorMap(*m, out, /*write_image=*/true); !s.ok()) {
    return Fail("import-ilc", s, kExitFailure);
  }
  std::printf("wrote %s: %d x %d px, %zu walls, %zu paths\n", out.c_str(), m->image.cols,
              m->image.rows, m->walls.size(), m->paths.size());
  return kExitOk;
}

int ImportImdf(int argc, char** argv) {
  const Subcommand cmd{
      "headway map import-imdf",
      "map_import_imdf_",
      "Turns an IMDF venue folder (level.geojson, unit.geojson, opening.geojson and optionally\n"
      "fixture.geojson, anchor.geojson, venue.geojson; WGS84) into one map per level, all in\n"
      "one east-north frame around the first anchor: walkable units free, unit boundaries\n"
      "walls except at openings, fixtures obstacles, paths from the free area's skeleton.\n"
      "Writes <venue>_L<ordinal>.yaml (+ .png) per level and lists the stairs, lifts and\n"
      "escalators it found.",
      {"o"}};
  if (std::optional<int> code =
          NeedArgument(cmd, argc, argv, "headway map import-imdf VENUE_DIR -o OUT_DIR"))
    return *code;
  const std::string dir = argv[3];
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 4)) return *code;
  const std::string out = absl::GetFlag(FLAGS_map_import_imdf_o);
  absl::StatusOr<io::ImdfVenue> v =
      io::ImportImdf(dir, absl::GetFlag(FLAGS_map_import_imdf_resolution),
                     absl::GetFlag(FLAGS_map_import_imdf_paths));
  if (!v.ok()) return Fail("import-imdf", v.status(), kExitFailure);
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec)
    return Fail("import-imdf", absl::PermissionDeniedError(out + ": " + ec.message()),
                kExitFailure);
  std::printf("%s: origin %.8f, %.8f; %zu levels, %d openings (%d off any wall, ignored)\n",
              v->name.c_str(), v->origin_lat_deg, v->origin_lon_deg, v->floors.size(), v->openings,
              v->openings_off_walls);
  for (const map::FloorMap& m : v->floors) {
    const std::string path = (std::filesystem::path(out) / (m.id + ".yaml")).string();
    if (absl::Status s = map::SaveFloorMap(m, path, /*write_image=*/true); !s.ok())
      return Fail("import-imdf", s, kExitFailure);
    std::printf("wrote %s: floor %d, %d x %d px, %zu walls, %zu paths\n", path.c_str(), m.floor,
                m.image.cols, m.image.rows, m.walls.size(), m.paths.size());
  }
  for (const map::FloorMap& m : v->floors)
    for (const map::Transition& t : m.transitions)
      std::printf("transition: %s '%s' on floor %d at (%.1f, %.1f) m\n", t.kind.c_str(),
                  t.id.c_str(), m.floor, t.xy_m.x(), t.xy_m.y());
  return kExitOk;
}

int Build(int argc, char** argv) {
  const Subcommand cmd{
      "headway map build",
      "map_build_",
      "Extracts walls (accessible-area boundary: Canny + Hough) and accessible paths\n"
      "(corridor centre lines: skeleton + Hough, merged) from a map's image. INPUT is a\n"
      "descriptor (headway or ROS map_server YAML) or an ILC floor folder. Walls or paths\n"
      "the input already has are kept unless --replace.",
      {"o"}};
  if (std::optional<int> code =
          NeedArgument(cmd, argc, argv, "headway map build INPUT -o OUT.yaml"))
    return *code;
  const std::string input = argv[3];
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 4)) return *code;
  const std::string out = absl::GetFlag(FLAGS_map_build_o);
  map::ExtractionSettings e;
  e.open_m = absl::GetFlag(FLAGS_map_build_open);
  e.close_m = absl::GetFlag(FLAGS_map_build_close);
  e.min_path_length_m = absl::GetFlag(FLAGS_map_build_min_path);
  e.min_wall_length_m = absl::GetFlag(FLAGS_map_build_min_wall);
  e.hough_gap_m = absl::GetFlag(FLAGS_map_build_gap);
  const bool replace = absl::GetFlag(FLAGS_map_build_replace);
  absl::StatusOr<map::FloorMap> m = std::filesystem::is_directory(input)
                                        ? io::ImportIlcFloor(input, 0.1, /*with_paths=*/false)
                                        : map::LoadFloorMap(input);
  if (!m.ok()) return Fail("build", m.status(), kExitFailure);
  absl::StatusOr<map::Extraction> x = map::ExtractWallsAndPaths(*m, e);
  if (!x.ok()) return Fail("build", x.status(), kExitFailure);
  if (replace || m->walls.empty()) m->walls = x->walls;
  if (replace || m->paths.empty()) m->paths = x->paths;
  m->image_file = m->id + ".png";
  if (absl::Status s = map::SaveFloorMap(*m, out, /*write_image=*/true); !s.ok()) {
    return Fail("build", s, kExitFailure);
  }
  std::printf("wrote %s: %d x %d px, accessible %.0f m^2, %zu walls, %zu paths\n", out.c_str(),
              m->image.cols, m->image.rows,
              cv::countNonZero(x->accessible) * m->resolution_m * m->resolution_m, m->walls.size(),
              m->paths.size());
  return kExitOk;
}

}  // namespace

int Beacons(int argc, char** argv) {
  const Subcommand cmd{
      "headway map beacons",
      "map_beacons_",
      "Calibrates a venue's BLE beacons from survey walks and writes them into a map: each\n"
      "transmitter heard on the walks is paired with one of the listed positions and gets a\n"
      "log-distance model (power at 1 m, exponent) fitted to its readings; headwayd then\n"
      "locates a phone's raw BLE scans against them. The survey: IPIN logfiles, the walker\n"
      "placed on straight lines between the POSI landmarks. Beacons already in the map with\n"
      "the same id are replaced; the others are kept.",
      {"survey", "o"}};
  if (std::optional<int> code =
          NeedArgument(cmd, argc, argv, "headway map beacons MAP.yaml --survey DIR -o OUT.yaml"))
    return *code;
  const std::string in = argv[3];
  if (std::optional<int> code = ParseFlagsOrExitCode(cmd, argc, argv, 4)) return *code;
  absl::StatusOr<map::FloorMap> m = map::LoadFloorMap(in);
  if (!m.ok()) return Fail("beacons", m.status(), kExitFailure);
  if (m->north_rotation_deg != 0)
    return Fail("beacons",
                absl::UnimplementedError(absl::StrCat(
                    in, ": north_rotation_deg is ", m->north_rotation_deg,
                    "; beacons are placed in an east-north frame, so only maps drawn north-up")),
                kExitFailure);
  std::optional<std::pair<double, double>> origin;
  if (const std::string o = absl::GetFlag(FLAGS_map_beacons_origin); !o.empty()) {
    const std::vector<std::string> ll = absl::StrSplit(o, ',');
    double lat, lon;
    if (ll.size() != 2 || !absl::SimpleAtod(ll[0], &lat) || !absl::SimpleAtod(ll[1], &lon))
      return Fail("beacons",
                  absl::InvalidArgumentError("--origin: want LAT,LON in degrees, got '" + o + "'"),
                  kExitUsage);
    origin.emplace(lat, lon);
  }
  absl::StatusOr<radio::IpinBeaconCalibration> cal = radio::CalibrateIpinBeacons(
      absl::GetFlag(FLAGS_map_beacons_survey), origin, absl::GetFlag(FLAGS_map_beacons_sites));
  if (!cal.ok()) return Fail("beacons", cal.status(), kExitFailure);
  std::printf(
      "%s: %zu BLE readings on %d survey walks; %zu sites listed (%s); frame origin %.8f, "
      "%.8f\n",
      absl::GetFlag(FLAGS_map_beacons_survey).c_str(), cal->readings, cal->logfiles,
      cal->sites.size(), cal->sites_path.c_str(), cal->origin_lat_deg, cal->origin_lon_deg);
  if (cal->beacons.empty())
    return Fail("beacons",
                absl::FailedPreconditionError(
                    "no transmitter could be paired with a listed position (too few readings, or "
                    "none that the positions explain)"),
                kExitFailure);
  for (const radio::FittedBeacon& b : cal->beacons) {
    std::printf(
        "%s -> %s at (%.1f, %.1f) m floor %d: P_1m %.1f dBm, n %.2f, %d readings, "
        "residual %.1f dB\n",
        b.site.c_str(), b.beacon.id.c_str(), b.beacon.xy_m.x(), b.beacon.xy_m.y(), b.beacon.floor,
        b.beacon.tx_power_dbm, b.beacon.path_loss_exponent, b.readings, b.rms_db);
    auto same = [&](const map::MapBeacon& x) { return x.id == b.beacon.id; };
    m->beacons.erase(std::remove_if(m->beacons.begin(), m->beacons.end(), same), m->beacons.end());
    m->beacons.push_back(b.beacon);
  }
  const std::string out = absl::GetFlag(FLAGS_map_beacons_o);
  // The image goes beside a descriptor written to another folder (its
  // path in the descriptor is relative).
  std::error_code ec;
  const auto dir_of = [](const std::string& p) {
    const std::filesystem::path d = std::filesystem::path(p).parent_path();
    return d.empty() ? std::filesystem::path(".") : d;
  };
  const bool same_dir = std::filesystem::equivalent(dir_of(in), dir_of(out), ec);
  if (absl::Status s = map::SaveFloorMap(*m, out, /*write_image=*/!same_dir); !s.ok())
    return Fail("beacons", s, kExitFailure);
  std::printf("wrote %s: %zu beacons (%zu calibrated, %zu of %zu sites unpaired)\n", out.c_str(),
              m->beacons.size(), cal->beacons.size(), cal->sites.size() - cal->beacons.size(),
              cal->sites.size());
  return kExitOk;
}

int RunMapCommand(int argc, char** argv) {
  const std::string sub = argc >= 3 ? argv[2] : "";
  if (sub == "office") return Office(argc, argv);
  if (sub == "info") return Info(argc, argv, false);
  if (sub == "render") return Info(argc, argv, true);
  if (sub == "import-ilc") return ImportIlc(argc, argv);
  if (sub == "import-imdf") return ImportImdf(argc, argv);
  if (sub == "build") return Build(argc, argv);
  if (sub == "beacons") return Beacons(argc, argv);
  std::fprintf(sub == "--help" ? stdout : stderr,
               "usage: headway map office [-o maps/office.yaml] | info MAP.yaml | render MAP.yaml "
               "-o OUT.png | import-ilc FLOOR_DIR -o OUT.yaml | import-imdf VENUE_DIR -o OUT_DIR | "
               "build INPUT -o OUT.yaml | beacons MAP.yaml --survey DIR -o OUT.yaml\n");
  return sub == "--help" ? kExitOk : kExitUsage;
}

}  // namespace headway::cli
