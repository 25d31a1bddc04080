#include "core/io/imdf.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <tuple>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/io/json.h"
#include "core/map/extraction.h"
#include "core/map/geo.h"
#include "opencv2/imgproc.hpp"

namespace headway::io {
namespace {

namespace fs = std::filesystem;

constexpr size_t kMaxVertices = 1'000'000;
// Opening ends within this of a unit edge's line cut a door into it, m.
constexpr double kOnEdgeM = 0.15;
// Around a level's outline in the image, m.
constexpr double kMarginM = 1.0;
// Hostile venues: at most this many levels and image pixels in all.
constexpr size_t kMaxLevels = 200;
constexpr int64_t kMaxTotalPixels = 200'000'000;

// Unit categories nobody walks in (IMDF 1.0.0 unit categories).
bool Walkable(const std::string& category) {
  static const std::set<std::string> kSolid = {
      "brick",     "column",      "concrete",  "drywall",    "glass",
      "nonpublic", "opentobelow", "structure", "vegetation", "wood"};
  return kSolid.count(category) == 0;
}
bool Transition(const std::string& category) {
  return category == "stairs" || category == "steps" || category == "elevator" ||
         category == "escalator" || category == "ramp" || category == "movingwalkway";
}

using Ring = std::vector<Eigen::Vector2d>;  // closed: last == first

struct Feature {
  std::string id, category, level_id;
  int ordinal = 0;
  bool has_ordinal = false;
  std::string name;
  std::string geometry;     // GeoJSON type, "" for a null geometry
  std::vector<Ring> rings;  // polygons' rings (closed), or one open line for LineStrings
  std::optional<Eigen::Vector2d> point_lat_lon;  // Point geometry: (lat, lon)
};

struct Reader {
  explicit Reader(std::string d) : dir(std::move(d)) {}
  std::string dir;
  size_t vertices = 0;

  // The (lon, lat) pair at `v` as (lat, lon).
  absl::Status LonLat(const JsonValue& v, const std::string& where, Eigen::Vector2d* lat_lon) {
    if (v.kind_case() != JsonValue::kListValue || v.list_value().values_size() < 2 ||
        !v.list_value().values(0).has_number_value() ||
        !v.list_value().values(1).has_number_value())
      return absl::InvalidArgumentError(absl::StrCat(where, ": a position is not [lon, lat]"));
    const double lon = v.list_value().values(0).number_value();
    const double lat = v.list_value().values(1).number_value();
    if (!(std::abs(lat) <= 90 && std::abs(lon) <= 180))
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": position (", lon, ", ", lat, ") is not WGS84 degrees"));
    if (++vertices > kMaxVertices)
      return absl::ResourceExhaustedError(
          absl::StrCat(where, ": more than ", kMaxVertices, " vertices in the venue"));
    *lat_lon = Eigen::Vector2d(lat, lon);
    return absl::OkStatus();
  }
  // Positions of a ring or line, in WGS84 (lat, lon) until the frame is
  // known; converted later.
  absl::Status Line(const JsonValue& v, const std::string& where, Ring* out) {
    if (v.kind_case() != JsonValue::kListValue)
      return absl::InvalidArgumentError(absl::StrCat(where, ": coordinates are not a list"));
    for (const JsonValue& p : v.list_value().values()) {
      Eigen::Vector2d ll;
      if (absl::Status st = LonLat(p, where, &ll); !st.ok()) return st;
      out->push_back(ll);
    }
    return absl::OkStatus();
  }

  absl::StatusOr<std::vector<Feature>> Read(const std::string& file, bool required) {
    const std::string path = (fs::path(dir) / file).string();
    std::error_code ec;
    if (!fs::exists(path, ec)) {
      if (required) return absl::NotFoundError(absl::StrCat(path, ": missing (IMDF needs it)"));
      return std::vector<Feature>();
    }
    absl::StatusOr<JsonValue> doc = ReadJsonFile(path);
    if (!doc.ok()) return doc.status();
    const JsonValue* features = JsonMember(*doc, "features");
    if (!features || features->kind_case() != JsonValue::kListValue)
      return absl::InvalidArgumentError(absl::StrCat(path, ": not a GeoJSON FeatureCollection"));
    std::vector<Feature> out;
    int index = 0;
    for (const JsonValue& f : features->list_value().values()) {
      const std::string where = absl::StrCat(path, ": feature ", index++);
      Feature feat;
      if (const JsonValue* id = JsonMember(f, "id"); id && id->has_string_value())
        feat.id = id->string_value();
      const JsonValue* props = JsonMember(f, "properties");
      auto text = [&](absl::string_view key) -> std::string {
        const JsonValue* v = props ? JsonMember(*props, key) : nullptr;
        return v && v->has_string_value() ? v->string_value() : "";
      };
      feat.category = text("category");
      feat.level_id = text("level_id");
      if (const JsonValue* o = props ? JsonMember(*props, "ordinal") : nullptr;
          o && o->has_number_value()) {
        if (!(std::abs(o->number_value()) <= 1000) ||
            o->number_value() != std::floor(o->number_value()))
          return absl::InvalidArgumentError(absl::StrCat(where, ": ordinal must be an integer"));
        feat.ordinal = static_cast<int>(o->number_value());
        feat.has_ordinal = true;
      }
      if (const JsonValue* n = props ? JsonMember(*props, "name") : nullptr) {
        if (n->has_string_value()) feat.name = n->string_value();
        if (n->has_struct_value() && !n->struct_value().fields().empty()) {
          // English, else the smallest language tag (map order is not stable).
          const auto& fields = n->struct_value().fields();
          auto pick = fields.find("en");
          if (pick == fields.end()) {
            pick = fields.begin();
            for (auto it = fields.begin(); it != fields.end(); ++it)
              if (it->first < pick->first) pick = it;
          }
          if (pick->second.has_string_value()) feat.name = pick->second.string_value();
        }
      }
      const JsonValue* type = JsonPath(f, {"geometry", "type"});
      const JsonValue* coords = JsonPath(f, {"geometry", "coordinates"});
      if (!type || !type->has_string_value() || !coords) {
        out.push_back(std::move(feat));  // IMDF allows null geometry (e.g. some venues' levels)
        continue;
      }
      const std::string& t = type->string_value();
      feat.geometry = t;
      absl::Status st;
      if (t == "Point") {
        Eigen::Vector2d ll;
        st = LonLat(*coords, where, &ll);
        feat.point_lat_lon = ll;
      } else if (t == "LineString") {
        feat.rings.emplace_back();
        st = Line(*coords, where, &feat.rings.back());
      } else if (t == "Polygon" || t == "MultiPolygon") {
        if (coords->kind_case() != JsonValue::kListValue)
          return absl::InvalidArgumentError(absl::StrCat(where, ": coordinates are not a list"));
        std::vector<const JsonValue*> polygons;
        if (t == "Polygon") {
          polygons.push_back(coords);
        } else {
          for (const JsonValue& p : coords->list_value().values()) polygons.push_back(&p);
        }
        for (const JsonValue* poly : polygons) {
          if (poly->kind_case() != JsonValue::kListValue || poly->list_value().values_size() == 0)
            return absl::InvalidArgumentError(absl::StrCat(where, ": empty polygon"));
          for (const JsonValue& ring : poly->list_value().values()) {
            feat.rings.emplace_back();
            if (st = Line(ring, where, &feat.rings.back()); !st.ok()) break;
            Ring& read = feat.rings.back();
            if (read.size() < 4)
              return absl::InvalidArgumentError(
                  absl::StrCat(where, ": a polygon ring needs at least 4 positions"));
            if (read.front() != read.back()) read.push_back(read.front());  // GeoJSON says closed
          }
          if (!st.ok()) break;
        }
      } else {
        return absl::InvalidArgumentError(absl::StrCat(where, ": unsupported geometry ", t));
      }
      if (!st.ok()) return st;
      out.push_back(std::move(feat));
    }
    return out;
  }
};

void ToLocal(const map::LocalTangentPlane& frame, std::vector<Feature>* features) {
  for (Feature& f : *features)
    for (Ring& r : f.rings)
      for (Eigen::Vector2d& p : r) p = frame.ToLocal(p.x(), p.y());
}

// The parts of edge a-b not covered by any opening lying along it.
// Marks in *used the openings that cut it.
void AddWallMinusOpenings(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                          const std::vector<map::Segment>& openings,
                          std::vector<map::Segment>* walls, std::vector<bool>* used) {
  const Eigen::Vector2d d = b - a;
  const double len = d.norm();
  if (len < 1e-6) return;
  const Eigen::Vector2d u = d / len;
  std::vector<std::pair<double, double>> gaps;  // along the edge, m
  for (size_t k = 0; k < openings.size(); ++k) {
    const map::Segment& o = openings[k];
    auto off = [&](const Eigen::Vector2d& p) {
      const Eigen::Vector2d v = p - a;
      return std::abs(v.x() * u.y() - v.y() * u.x());
    };
    if (off(o.a) > kOnEdgeM || off(o.b) > kOnEdgeM) continue;
    double t0 = (o.a - a).dot(u), t1 = (o.b - a).dot(u);
    if (t0 > t1) std::swap(t0, t1);
    t0 = std::max(t0, 0.0);
    t1 = std::min(t1, len);
    if (t1 - t0 > 0.05) {
      gaps.emplace_back(t0, t1);
      (*used)[k] = true;
    }
  }
  std::sort(gaps.begin(), gaps.end());
  double from = 0;
  for (const auto& [g0, g1] : gaps) {
    if (g0 > from + 1e-3) walls->push_back({a + from * u, a + g0 * u});
    from = std::max(from, g1);
  }
  if (len > from + 1e-3) walls->push_back({a + from * u, b});
}

// Walls on one line (within 1 cm and 0.1 deg) that overlap or touch merge
// into one segment; O(n^2), fine for a level's few thousand edges.
std::vector<map::Segment> MergeCollinear(const std::vector<map::Segment>& walls) {
  std::vector<map::Segment> out;
  std::vector<bool> done(walls.size(), false);
  for (size_t i = 0; i < walls.size(); ++i) {
    if (done[i]) continue;
    const Eigen::Vector2d a = walls[i].a, d = walls[i].b - walls[i].a;
    const double len = d.norm();
    done[i] = true;
    if (len < 1e-6) continue;
    const Eigen::Vector2d u = d / len;
    auto off = [&](const Eigen::Vector2d& p) {
      const Eigen::Vector2d v = p - a;
      return std::abs(v.x() * u.y() - v.y() * u.x());
    };
    std::vector<std::pair<double, double>> spans = {{0.0, len}};
    for (size_t j = i + 1; j < walls.size(); ++j) {
      if (done[j] || off(walls[j].a) > 0.01 || off(walls[j].b) > 0.01) continue;
      double t0 = (walls[j].a - a).dot(u), t1 = (walls[j].b - a).dot(u);
      if (t0 > t1) std::swap(t0, t1);
      spans.emplace_back(t0, t1);
      done[j] = true;
    }
    std::sort(spans.begin(), spans.end());
    double from = spans[0].first, to = spans[0].second;
    for (size_t k = 1; k <= spans.size(); ++k) {
      if (k < spans.size() && spans[k].first <= to + 1e-3) {
        to = std::max(to, spans[k].second);
        continue;
      }
      out.push_back({a + from * u, a + to * u});
      if (k < spans.size()) std::tie(from, to) = spans[k];
    }
  }
  return out;
}

}  // namespace

absl::StatusOr<ImdfVenue> ImportImdf(const std::string& dir, double resolution_m, bool with_paths) {
  if (!(resolution_m >= 0.02 && resolution_m <= 1))
    return absl::InvalidArgumentError("resolution_m must be in [0.02, 1]");
  Reader r(dir);
  absl::StatusOr<std::vector<Feature>> levels = r.Read("level.geojson", true);
  if (!levels.ok()) return levels.status();
  absl::StatusOr<std::vector<Feature>> units = r.Read("unit.geojson", true);
  if (!units.ok()) return units.status();
  absl::StatusOr<std::vector<Feature>> openings = r.Read("opening.geojson", false);
  if (!openings.ok()) return openings.status();
  absl::StatusOr<std::vector<Feature>> fixtures = r.Read("fixture.geojson", false);
  if (!fixtures.ok()) return fixtures.status();
  absl::StatusOr<std::vector<Feature>> anchors = r.Read("anchor.geojson", false);
  if (!anchors.ok()) return anchors.status();
  absl::StatusOr<std::vector<Feature>> venues = r.Read("venue.geojson", false);
  if (!venues.ok()) return venues.status();

  ImdfVenue venue;
  venue.name = !venues->empty() && !venues->front().name.empty()
                   ? venues->front().name
                   : fs::path(dir).filename().string();
  // The frame's origin: the first anchor, else the mean of the levels'
  // outline vertices.
  Eigen::Vector2d origin = Eigen::Vector2d::Zero();
  bool have_origin = false;
  for (const Feature& a : *anchors) {
    if (a.point_lat_lon) {
      origin = *a.point_lat_lon;
      have_origin = true;
      break;
    }
  }
  if (!have_origin) {
    int n = 0;
    for (const Feature& l : *levels)
      for (const Ring& ring : l.rings)
        for (const Eigen::Vector2d& p : ring) {
          origin += p;
          ++n;
        }
    if (n == 0) return absl::InvalidArgumentError(absl::StrCat(dir, ": no level has a geometry"));
    origin /= n;
  }
  std::string error;
  if (!map::LocalTangentPlane::IsValidOrigin(origin.x(), origin.y(), &error))
    return absl::InvalidArgumentError(absl::StrCat(dir, ": ", error));
  const map::LocalTangentPlane frame(origin.x(), origin.y());
  venue.origin_lat_deg = origin.x();
  venue.origin_lon_deg = origin.y();
  for (auto* fs_ : {&*levels, &*units, &*openings, &*fixtures}) ToLocal(frame, fs_);

  std::map<std::string, const Feature*> level_by_id;
  std::set<int> ordinals;
  for (const Feature& l : *levels) {
    if (l.id.empty() || !l.has_ordinal)
      return absl::InvalidArgumentError(
          absl::StrCat(dir, "/level.geojson: every level needs an id and an ordinal"));
    if (!ordinals.insert(l.ordinal).second)
      return absl::InvalidArgumentError(
          absl::StrCat(dir, "/level.geojson: two levels with ordinal ", l.ordinal));
    if (!level_by_id.emplace(l.id, &l).second)
      return absl::InvalidArgumentError(
          absl::StrCat(dir, "/level.geojson: two levels with id '", l.id, "'"));
    if (!l.geometry.empty() && l.geometry != "Polygon" && l.geometry != "MultiPolygon")
      return absl::InvalidArgumentError(absl::StrCat(dir, "/level.geojson: level '", l.id,
                                                     "' is a ", l.geometry,
                                                     ", not a Polygon or MultiPolygon"));
  }
  auto level_of = [&](const Feature& f, const std::string& file) -> absl::StatusOr<const Feature*> {
    auto it = level_by_id.find(f.level_id);
    if (it == level_by_id.end())
      return absl::InvalidArgumentError(absl::StrCat(dir, "/", file, ": feature '", f.id,
                                                     "' names level_id '", f.level_id,
                                                     "', which level.geojson does not have"));
    return it->second;
  };
  for (const auto& [file, list] :
       {std::pair<std::string, const std::vector<Feature>*>{"unit.geojson", &*units},
        {"opening.geojson", &*openings},
        {"fixture.geojson", &*fixtures}}) {
    const bool lines = file == "opening.geojson";
    for (const Feature& f : *list) {
      if (absl::StatusOr<const Feature*> l = level_of(f, file); !l.ok()) return l.status();
      const bool ok =
          lines ? f.geometry == "LineString" && !f.rings.empty() && f.rings.front().size() >= 2
                : f.geometry.empty() || f.geometry == "Polygon" || f.geometry == "MultiPolygon";
      if (!ok)
        return absl::InvalidArgumentError(absl::StrCat(
            dir, "/", file, ": feature '", f.id, "' has a ",
            f.geometry.empty() ? "null" : f.geometry, " geometry; ",
            lines ? "an opening is a LineString of 2+ positions" : "expected a Polygon"));
    }
  }

  if (levels->size() > kMaxLevels)
    return absl::InvalidArgumentError(
        absl::StrCat(dir, ": ", levels->size(), " levels; at most ", kMaxLevels));
  int64_t total_pixels = 0;
  std::vector<const Feature*> sorted;
  for (const Feature& l : *levels) sorted.push_back(&l);
  std::sort(sorted.begin(), sorted.end(),
            [](const Feature* a, const Feature* b) { return a->ordinal < b->ordinal; });
  for (const Feature* level : sorted) {
    // Extent: the level's outline and its units.
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(INFINITY), hi = -lo;
    auto grow = [&](const Feature& f) {
      for (const Ring& ring : f.rings)
        for (const Eigen::Vector2d& p : ring) {
          lo = lo.cwiseMin(p);
          hi = hi.cwiseMax(p);
        }
    };
    grow(*level);
    for (const Feature& u : *units)
      if (u.level_id == level->id) grow(u);
    if (!lo.allFinite())
      return absl::InvalidArgumentError(
          absl::StrCat(dir, ": level '", level->id, "' has neither an outline nor units"));
    lo -= Eigen::Vector2d::Constant(kMarginM);
    hi += Eigen::Vector2d::Constant(kMarginM);
    map::FloorMap m;
    m.id = absl::StrCat(venue.name, "_L", level->ordinal);
    std::replace_if(
        m.id.begin(), m.id.end(),
        [](char c) {
          return !(std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_');
        },
        '_');
    m.venue = m.id.substr(0, m.id.rfind("_L"));  // the sanitised venue name: one per level's map
    m.floor = level->ordinal;
    m.image_file = m.id + ".png";
    m.resolution_m = resolution_m;
    m.origin_m = lo;
    const int cols = static_cast<int>(std::ceil((hi.x() - lo.x()) / resolution_m));
    const int rows = static_cast<int>(std::ceil((hi.y() - lo.y()) / resolution_m));
    total_pixels += static_cast<int64_t>(cols) * rows;
    if (static_cast<int64_t>(cols) * rows > 100'000'000 || total_pixels > kMaxTotalPixels)
      return absl::InvalidArgumentError(
          absl::StrCat(dir, ": level '", level->id, "' spans ", hi.x() - lo.x(), " x ",
                       hi.y() - lo.y(), " m: too large an image at ", resolution_m,
                       " m per pixel (at most 10^8 pixels a level, ", kMaxTotalPixels, " in all)"));
    m.image = cv::Mat(rows, cols, CV_8UC1, cv::Scalar(205));  // unknown outside the level
    // OpenCV's integer points are pixel centres (FloorMap::Occupancy puts
    // pixel c over [c, c + 1) * resolution): shift by half a pixel, with 4
    // fractional bits.
    constexpr int kShift = 4;
    auto px = [&](const Eigen::Vector2d& p) {
      const double col = (p.x() - lo.x()) / resolution_m - 0.5;
      const double row = rows - (p.y() - lo.y()) / resolution_m - 0.5;
      return cv::Point(static_cast<int>(std::lround(col * (1 << kShift))),
                       static_cast<int>(std::lround(row * (1 << kShift))));
    };
    auto fill = [&](const Feature& f, uint8_t value) {
      std::vector<std::vector<cv::Point>> polys;
      for (const Ring& ring : f.rings) {
        polys.emplace_back();
        for (const Eigen::Vector2d& p : ring) polys.back().push_back(px(p));
      }
      polys.erase(std::remove_if(polys.begin(), polys.end(),
                                 [](const std::vector<cv::Point>& p) { return p.size() < 3; }),
                  polys.end());
      if (!polys.empty()) cv::fillPoly(m.image, polys, cv::Scalar(value), cv::LINE_8, kShift);
    };
    fill(*level, 0);  // inside the level: solid unless a unit says otherwise
    std::vector<map::Segment> doors;
    for (const Feature& o : *openings) {
      if (o.level_id != level->id) continue;
      for (const Ring& line : o.rings)
        for (size_t k = 0; k + 1 < line.size(); ++k) doors.push_back({line[k], line[k + 1]});
    }
    std::vector<map::Segment> walls;
    std::vector<bool> used(doors.size(), false);
    for (const Feature& u : *units) {
      if (u.level_id != level->id) continue;
      const bool walkable = Walkable(u.category);
      fill(u, walkable ? 254 : 0);
      if (walkable) {
        for (const Ring& ring : u.rings)
          for (size_t k = 0; k + 1 < ring.size(); ++k)
            AddWallMinusOpenings(ring[k], ring[k + 1], doors, &walls, &used);
      }
      if (Transition(u.category)) {
        Eigen::Vector2d c = Eigen::Vector2d::Zero();
        int n = 0;
        for (const Ring& ring : u.rings)
          for (size_t k = 0; k + 1 < ring.size(); ++k, ++n) c += ring[k];
        m.transitions.push_back({n ? c / n : c, u.category, u.id});
      }
    }
    const int placed = static_cast<int>(std::count(used.begin(), used.end(), true));
    venue.openings += placed;
    venue.openings_off_walls += static_cast<int>(doors.size()) - placed;
    for (const Feature& f : *fixtures) {
      if (f.level_id != level->id) continue;
      fill(f, 0);
      for (const Ring& ring : f.rings)
        for (size_t k = 0; k + 1 < ring.size(); ++k) walls.push_back({ring[k], ring[k + 1]});
    }
    // Collinear walls that overlap (two units' shared edge, a corridor's
    // long edge against rooms' short ones) become one wall per stretch.
    m.walls = MergeCollinear(walls);
    // The walls in the image too (the skeleton must not run through them),
    // doors left open.
    for (const map::Segment& w : m.walls)
      cv::line(m.image, px(w.a), px(w.b), cv::Scalar(0), 1, cv::LINE_8, kShift);
    // Doors that cut a wall are open in the image too.
    for (size_t k = 0; k < doors.size(); ++k)
      if (used[k])
        cv::line(m.image, px(doors[k].a), px(doors[k].b), cv::Scalar(254), 2, cv::LINE_8, kShift);
    if (with_paths) {
      absl::StatusOr<map::Extraction> x = map::ExtractWallsAndPaths(m);
      if (!x.ok()) return x.status();
      m.paths = x->paths;
    }
    venue.floors.push_back(std::move(m));
  }
  return venue;
}

}  // namespace headway::io
